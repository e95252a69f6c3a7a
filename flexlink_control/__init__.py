"""flexlink_control."""
