"""flexlink_model."""
