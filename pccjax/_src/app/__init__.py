"""The command line, the compilation cache, plotting."""
