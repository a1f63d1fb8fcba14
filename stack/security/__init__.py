"""Identities, certificates and the Zenoh access-control policy generated from the topic catalog."""
