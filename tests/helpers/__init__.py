"""Test helpers shared by the test files (fixtures that are not pytest conftest fixtures)."""
