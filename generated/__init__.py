# Written by `make derive` from derive/; do not edit by hand.
"""Code generated from derive/ by `make derive`."""
