"""Boxes, statuses, batching over devices and threads, progress lines."""
