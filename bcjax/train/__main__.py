from bcjax.train.cli import main

main()
