"""The next visit: low-quality regions of a reconstruction -> new views and mission files."""
