from ask4help.cli.app import main

main()
