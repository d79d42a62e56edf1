from services.rtde.main import main

main()
