"""flexlink_hw."""
