from plant_emulator.emulator import main

main()
