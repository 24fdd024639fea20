"""Thin typer commands, one per DVC stage: parse, load config, call pipeline, write."""
