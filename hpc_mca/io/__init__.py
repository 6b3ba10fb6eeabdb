"""io: sensor records (netCDF), state dumps and, later, checkpoints (HDF5)."""
