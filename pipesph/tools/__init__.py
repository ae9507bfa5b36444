"""Built-in tools. Each module holds one family; all register through ``pipesph.builtins``."""
