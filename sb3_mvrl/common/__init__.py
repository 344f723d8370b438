"""Common building blocks shared by the multi-view algorithms."""
