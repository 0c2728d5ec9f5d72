"""Test support shared by the tests and the benchmark scripts (not part of the product)."""
