# Ingest tests. Fixtures are written by the real tools where one exists (NumPy for npz and the
# pickled CALVIN annotations, libhdf5/h5py for HDF5); see tests/ingest/fixtures/.
pmp_add_test(pmp_ingest_driver_test driver_test.cpp LIBS pmp::ingest)
