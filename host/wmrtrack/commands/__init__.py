"""The `wmrtrack` subcommands, a module per group (cli.py lists them): each has a
``register(sub)`` that adds its subcommands to the parser and the functions that run them."""
