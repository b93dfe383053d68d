"""Study specs: pydantic models, YAML loading (extends, --set), search spaces; errors name file, key path and value."""
