# The base library.
pmp_add_test(core_test core_test.cpp LIBS pmp::core)
