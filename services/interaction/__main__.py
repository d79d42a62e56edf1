from services.interaction.main import main

main()
