"""The MAVLink both processes speak: the frame codec (codec), the shared conventions (ids, rates,
parameters, the layouts of DEBUG_FLOAT_ARRAY, conventions) and telemetry logs (tlog)."""
