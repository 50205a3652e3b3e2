"""What the vehicle (sim_vehicle) and the controller side (quadftc) both stand on: the known
dynamics of the quadrotor (model), airframes, frames, waveforms, the failure mapping, truth logs,
data files, argument and process helpers, and the MAVLink codec and conventions (mavlink).
sim_vehicle imports nothing of quadftc but this package; the import graph is checked by
tests/test_import_graph.py."""
