from service.daemon import main

main()
