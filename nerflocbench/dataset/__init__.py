"""Dataset builder, HDF5 shards and the torch Dataset over them."""
