"""Training the object network from the data engine's grasp shards (`ihoi train`)."""
