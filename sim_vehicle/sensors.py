"""The sensors a PX4-API autopilot reads: IMU, magnetometer, barometer (HIL_SENSOR) and GPS (HIL_GPS).

What ``sim-vehicle --px4-sim`` sends is not the truth: an autopilot's estimator (PX4's EKF2) has to
see what real sensors give it. Every reading is

    reading = physical value + bias + noise

with a *bias* that is constant through a run (drawn once per axis, N(0, bias^2)) and white
*noise* drawn for every sample (N(0, noise^2)); GPS position errors are correlated in time (a
first-order Gauss-Markov process: what a GPS receiver's position wanders by), and GPS fixes come
at their own rate and a fixed latency. All draws come from one ``random.Random(seed)``, so a run
repeats exactly for the same seed and sequence of calls.

Units: accelerometer m/s^2, gyro rad/s (body FRD), magnetometer gauss, barometer as the pressure
altitude m (HIL_SENSOR carries both it and the ISA pressure in hPa that it implies), temperature
degC; GPS metres and m/s (NED). Bit-identical samples never occur: PX4's data validator flags a
sensor that repeats a value 100 times as stale.

The default magnitudes are those of the consumer MEMS IMUs and GPS receivers PX4 flies with (the
IMU densities of PX4's Gazebo models, about 0.004 m/s^2/sqrt(Hz) and 0.0003 rad/s/sqrt(Hz), at
250 Hz), small enough for PX4's preflight checks (bias estimates, GPS drift below 0.1 m/s at rest).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

EARTH_RADIUS = 6378137.0  #: m (WGS-84 equatorial radius), for the equirectangular lat/lon of the local frame


@dataclass(frozen=True)
class SensorSpec:
    """Error magnitudes of the sensors (standard deviations) and the GPS's timing."""

    accel_noise: float = 0.06  #: m/s^2 per sample
    accel_bias: float = 0.03  #: m/s^2 per axis
    gyro_noise: float = 0.005  #: rad/s per sample
    gyro_bias: float = 0.003  #: rad/s per axis
    mag_noise: float = 0.004  #: gauss per sample
    mag_bias: float = 0.005  #: gauss per axis
    baro_noise: float = 0.1  #: m of pressure altitude per sample
    baro_bias: float = 0.5  #: m of pressure altitude
    temperature: float = 25.0  #: degC, the air and sensor temperature
    temperature_noise: float = 0.02  #: degC per sample
    temperature_bias: float = 1.0  #: degC
    gps_rate: float = 10.0  #: fixes per second of simulated time
    gps_latency: float = 0.1  #: s from the instant a fix describes to when it is sent (PX4's EKF2_GPS_DELAY is 0.11 s)
    gps_horizontal: float = 0.05  #: m, standard deviation of the correlated position error, each horizontal axis
    gps_vertical: float = 0.1  #: m, the same for the altitude
    gps_correlation: float = 2.0  #: s, correlation time of the position error
    gps_velocity_noise: float = 0.03  #: m/s per fix, each axis
    gps_eph: float = 0.3  #: m, the horizontal accuracy the fix reports (PX4 wants <= 3 m)
    gps_epv: float = 0.4  #: m, the vertical accuracy the fix reports
    gps_satellites: int = 10  #: satellites used (PX4 wants >= 6)

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if name in ("temperature", "gps_satellites"):
                continue
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"sensor spec {name} must be a finite number >= 0, got {value!r}")
        if not self.gps_rate > 0.0:
            raise ValueError(f"sensor spec gps_rate must be > 0 fixes per second, got {self.gps_rate!r}")
        if not 0 <= self.gps_satellites <= 255:
            raise ValueError(f"sensor spec gps_satellites must lie in 0..255, got {self.gps_satellites!r}")


    @classmethod
    def perfect(cls) -> "SensorSpec":
        """Sensors without noise or bias (GPS timing as the defaults): the physical values exactly."""
        return cls(**{name: 0.0 for name in ("accel_noise", "accel_bias", "gyro_noise", "gyro_bias", "mag_noise",
                                             "mag_bias", "baro_noise", "baro_bias", "temperature_noise",
                                             "temperature_bias", "gps_horizontal", "gps_vertical",
                                             "gps_velocity_noise")})


@dataclass(frozen=True)
class GpsFix:
    """One GPS fix: NED position (m, local frame) and velocity (m/s) with the time it describes (s)."""

    t: float
    north: float
    east: float
    down: float
    vn: float
    ve: float
    vd: float


class SensorModel:
    """Biased, noisy readings of the IMU, magnetometer, barometer and GPS, all from one seed."""

    def __init__(self, spec: SensorSpec = SensorSpec(), seed: int = 0):
        self.spec, self.seed = spec, seed
        self.reset()

    def reset(self) -> None:
        """Draw the biases and restart every random stream, as at the start of a run."""
        s = self.spec
        rng = self.rng = random.Random(self.seed)
        self.accel_bias = tuple(rng.gauss(0.0, s.accel_bias) for _ in range(3))
        self.gyro_bias = tuple(rng.gauss(0.0, s.gyro_bias) for _ in range(3))
        self.mag_bias = tuple(rng.gauss(0.0, s.mag_bias) for _ in range(3))
        self.baro_bias = rng.gauss(0.0, s.baro_bias)
        self.temperature_bias = rng.gauss(0.0, s.temperature_bias)
        self.gps_error = [rng.gauss(0.0, s.gps_horizontal), rng.gauss(0.0, s.gps_horizontal),
                          rng.gauss(0.0, s.gps_vertical)]  #: the position error now (stationary start), m
        self.gps_queue: deque[GpsFix] = deque()  #: fixes taken, not yet sent (the latency)
        self.next_fix = 0.0  #: s, when the next fix is taken

    def hil_sensor(self, accel, gyro, mag, height: float) -> tuple:
        """The 13 float fields of HIL_SENSOR from the physical values: specific force (m/s^2, FRD),
        body rates (rad/s, FRD), magnetic field (gauss, body FRD) and height above the origin (m):
        xacc..zacc, xgyro..zgyro, xmag..zmag, abs_pressure (hPa), diff_pressure (0: none),
        pressure_alt (m), temperature (degC)."""
        s, g = self.spec, self.rng.gauss
        ab, gb, mb = self.accel_bias, self.gyro_bias, self.mag_bias
        altitude = height + self.baro_bias + g(0.0, s.baro_noise)
        return (accel[0] + ab[0] + g(0.0, s.accel_noise), accel[1] + ab[1] + g(0.0, s.accel_noise),
                accel[2] + ab[2] + g(0.0, s.accel_noise),
                gyro[0] + gb[0] + g(0.0, s.gyro_noise), gyro[1] + gb[1] + g(0.0, s.gyro_noise),
                gyro[2] + gb[2] + g(0.0, s.gyro_noise),
                mag[0] + mb[0] + g(0.0, s.mag_noise), mag[1] + mb[1] + g(0.0, s.mag_noise),
                mag[2] + mb[2] + g(0.0, s.mag_noise),
                isa_pressure(altitude), 0.0, altitude,
                s.temperature + self.temperature_bias + g(0.0, s.temperature_noise))

    def gps(self, t: float, north: float, east: float, down: float, vn: float, ve: float, vd: float,
            take: bool = True) -> GpsFix | None:
        """Offer the position (m, NED) and velocity (m/s) at time ``t`` (s); return the fix due to be
        sent now, if any. A fix is taken every 1 / gps_rate s (``take`` False: the receiver loses it)
        and sent gps_latency s later."""
        s = self.spec
        if t >= self.next_fix - 1e-9:
            period = 1.0 / s.gps_rate
            self.next_fix = max(self.next_fix + period, t + 0.5 * period)
            self._wander(period)
            if take:
                e, g = self.gps_error, self.rng.gauss
                self.gps_queue.append(GpsFix(t, north + e[0], east + e[1], down + e[2], vn + g(0.0, s.gps_velocity_noise),
                                             ve + g(0.0, s.gps_velocity_noise), vd + g(0.0, s.gps_velocity_noise)))
        queue = self.gps_queue
        if queue and queue[0].t + s.gps_latency <= t + 1e-9:
            return queue.popleft()
        return None

    def _wander(self, dt: float) -> None:
        """Advance the GPS position error by dt s (first-order Gauss-Markov, stationary variance)."""
        s, e, g = self.spec, self.gps_error, self.rng.gauss
        a = math.exp(-dt / s.gps_correlation) if s.gps_correlation > 0.0 else 0.0
        k = math.sqrt(1.0 - a * a)
        e[0] = a * e[0] + k * g(0.0, s.gps_horizontal)
        e[1] = a * e[1] + k * g(0.0, s.gps_horizontal)
        e[2] = a * e[2] + k * g(0.0, s.gps_vertical)


def isa_pressure(altitude: float) -> float:
    """Static pressure (hPa) of the ISA troposphere at ``altitude`` m above the 1013.25 hPa level,
    held at its ends beyond +-44 km (so that no fault makes it complex or negative)."""
    return 1013.25 * min(max(1.0 - 2.25577e-5 * altitude, 0.0), 2.0) ** 5.25588


def local_to_global(origin: tuple[float, float, float], north: float, east: float, down: float):
    """(lat deg, lon deg, altitude m AMSL) of a point of the local NED frame about ``origin``
    (lat, lon deg, altitude m); equirectangular, exact enough within kilometres of the origin."""
    lat0, lon0, alt0 = origin
    return (lat0 + math.degrees(north / EARTH_RADIUS),
            lon0 + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat0)))),
            alt0 - down)
