"""Planning, pure: a validated spec -> runs with content-hash run keys, and the power of its design."""
