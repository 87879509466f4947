"""The chambers' actuation map and the force allocation (eq. 2, 9)."""
