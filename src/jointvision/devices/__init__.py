"""Hardware behind small interfaces, each with a fake for tests."""
