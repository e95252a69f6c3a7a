"""flexlink_bringup."""
