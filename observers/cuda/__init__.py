"""The optional CUDA C particle filter (see binding.py) and its host build for the tests."""
