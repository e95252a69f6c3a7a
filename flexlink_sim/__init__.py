"""flexlink_sim."""
