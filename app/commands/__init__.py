"""The `symrl-robot` commands, one module per concern; app/cli.py assembles them."""
