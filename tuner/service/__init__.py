"""The Zenoh face of the drives on a bus."""
