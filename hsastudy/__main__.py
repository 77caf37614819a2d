from hsastudy.cli import main

main()
