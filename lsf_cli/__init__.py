"""The `lsf` command line."""
