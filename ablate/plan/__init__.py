"""Planning, pure: a validated spec -> runs with content-hash run keys (the design: ablate.design)."""
