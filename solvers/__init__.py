"""Backends behind allocator.allocate(), one module per solver (registered in allocator.backends)."""
