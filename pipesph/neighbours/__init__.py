"""Neighbour search: cell-linked lists."""
