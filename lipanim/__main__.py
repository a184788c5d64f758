from lipanim.cli import main

main()
