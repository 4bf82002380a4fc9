from plant_emulator.launch import main

main()
