from services.pid.main import main

main()
