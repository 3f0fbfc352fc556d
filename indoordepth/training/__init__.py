"""Training data path: key-set sampling, augmentation, and the shard dataset and loader."""
