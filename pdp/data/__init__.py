"""Data collection from experts, the on-disk dataset and windowed sampling."""
