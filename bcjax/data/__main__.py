from bcjax.data.cli import main

main()
