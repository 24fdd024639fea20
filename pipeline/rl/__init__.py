"""Policy learning: offline IQL (batched over seeds) and online PEBBLE/SAC."""
