"""Initial conditions of the paper's cases, registered as case tools."""
