from bcjax.eval.cli import main

main()
