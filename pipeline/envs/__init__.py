"""Environment factories, observation specs and scripted experts."""
