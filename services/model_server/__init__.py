"""Model server: artifacts from a directory, predictions over a Zenoh queryable, weights for local use."""
