"""`absim bench control`: every firmware on every scenario of the library, on the compiled closed loop."""
