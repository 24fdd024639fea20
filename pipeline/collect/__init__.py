"""Dataset collectors: source trajectories, scripted mixed-quality and PEBBLE target datasets."""
