"""Subcommands of the trialstats CLI, one module each."""
