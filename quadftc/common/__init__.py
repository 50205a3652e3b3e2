"""What the vehicle (sim_vehicle) and the controller side (quadftc) both stand on: the known
dynamics of the quadrotor (model). sim_vehicle imports nothing of quadftc but this package and the
shared conventions; the import graph is checked by tests/test_import_graph.py."""
