"""Training deep Koopman models: with a Lightning Trainer, or in the plain loop (`ensemble`)."""
