"""The factory's public-key infrastructure: a CA, identity certificates and their folders (`minifab pki`)."""
