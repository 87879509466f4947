"""Scenarios, margins, the box check and search (Alg. 1, 2), certification, box growth."""
