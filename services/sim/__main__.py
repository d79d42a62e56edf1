from services.sim.main import main

main()
