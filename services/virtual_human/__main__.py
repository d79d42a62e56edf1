from services.virtual_human.main import main

main()
