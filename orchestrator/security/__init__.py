"""Secure runs: the certificates (`fleet certs`), the access rules, and the Zenoh routers that
enforce them, locally and on every host."""
