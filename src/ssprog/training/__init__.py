"""Training deep Koopman models with Lightning."""
