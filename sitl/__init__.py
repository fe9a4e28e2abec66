"""The bundled autopilot emulator: behaves like ArduPilot Rover (boat or rover frame) on the wire.

It simulates the vehicle physics and the time-varying disturbances of the paper, and talks to any
controller only over MAVLink. It never imports the controller, the estimators or the planners;
pure shared helpers (schedules, geodesy, profiles) are fine.

Start it
--------
``python -m sitl --vehicle usv --scenario usv-s2 --seed 7 --speedup 10`` or the same flags after
``tvpomdp-hil sitl``. Links: ``--link tcpin:127.0.0.1:5760`` (default), ``udpout:127.0.0.1:14550``,
``udpin:127.0.0.1:14551``; repeat ``--link`` for several; port 0 picks a free port. On startup it
prints one ``sitl: link KIND:HOST:PORT`` line per endpoint and then ``sitl: ready (...)``; on exit one
``sitl: stopped at sim S s after W s wall (R sim-s/wall-s, C sim-s/cpu-s); ...`` line. ``--duration SIM_S`` and
``--max-wall-s S`` make it stop by itself; SIGTERM/SIGINT stop it cleanly.

On the wire
-----------
MAVLink 2, ardupilotmega dialect, sysid 1 compid 1, HEARTBEAT 1 Hz with type 11 (boat, FRAME_CLASS 2)
or 10 (rover), autopilot 3, Rover's mode numbers, base_mode and system_status as the real
ArduRover V4.7.0-dev does; the parameter set is Rover's own 1235 parameters in its order plus the
emulator's extras (:data:`sitl.params.EXTRA_PARAMS`). Default streams are Rover's 1 Hz set, except
GPS_RAW_INT which goes out with every fix (SIM_GPS1_HZ, 10 Hz by default; ArduPilot streams it at
1 Hz — request an interval if you depend on either).

Boot takes 5 simulated seconds: INITIALISING until 1 s, GPS fix at 2 s, EKF origin and home at 3 s,
pre-arm checks pass from 5 s ("EKF3 IMU0 is using GPS"). ``--boot ardupilot`` replays the real SITL's
recorded timeline instead (fix at 10 s, origin at 19.9 s, armable at 42.1 s).

Sensors and estimate: GPS_RAW_INT is the raw fix, the true position plus N(0, σ²) per axis per fix
(σ = SIM_GPS1_HSIGMA, from the scenario, 1.5 m), fix_type 6, 10 satellites; its vel/cog carry the true
ground velocity plus N(0, σ_v²) per axis with σ_v = SIM_GPS1_VERR_X/Y, by default σ·√2 (what
differencing two fixes 1 s apart gives, so velocity says no more than positions do; set it to 0.1
for a realistic Doppler receiver). GLOBAL_POSITION_INT / LOCAL_POSITION_NED / AHRS2 are the
autopilot's own complementary-filter estimate (dead reckoning on compass heading and hull/wheel
speed, position blended with each fix, drift learned slowly from GPS velocity): ≈ 0.35 m noise, a
lag of seconds, never the truth. ATTITUDE.yaw is the true heading (the disturbance does not turn it).

Signing: ``--signing-key FILE|PASSPHRASE`` (or SETUP_SIGNING at run time) signs every outgoing
frame and drops unsigned input except on the first ``--link`` (ArduPilot's SERIAL0) and for RADIO /
RADIO_STATUS.

Ground truth (evaluation only — a controller must not estimate from these)
-------------------------------------------------------------------------
- SIMSTATE: true lat/lng (degE7), true yaw; 1 Hz default (EXTRA1 group), rate settable.
- NAMED_VALUE_FLOAT ``TRUE_T``: the true T_t of the current disturbance period, i.e. T at the
  period's start, the probability that period was drawn with;
  ``TRUE_DEV``: that period's course deviation θ in degrees (0.0 when nominal; positive = ground
  track rotated clockwise from the heading); ``TRUE_PER``: the period index (-1 before arming);
  ``MISSION_T``: seconds since the first arming (-1 before). All four go out at 1 Hz (EXT_STAT
  group) and once more at the start of every disturbance period.

Mission time ``t`` (the schedule's clock) starts at the first arming; before it ``T = T(0)`` and the
vehicle is undisturbed. Period ``k`` covers mission time ``[k P, (k+1) P)``, P = SIM_DIST_PERIOD.

Lockstep protocol (``--lockstep``)
---------------------------------
Simulated time stands still until a client asks for it to move:

1. Any client sends TIMESYNC with ``tc1 = 0`` (``ts1`` any value, e.g. its own clock in ns).
2. The SITL first handles every message received before that TIMESYNC, in order, at the current
   simulated time; then advances one frame (``--lockstep-frame-ms``, default 100 ms = one GPS period
   at 10 Hz, i.e. 5 physics ticks of 20 ms), emitting all telemetry that falls due inside the frame.
3. Finally it answers with TIMESYNC ``tc1 = simulated time in ns`` at the end of the frame,
   ``ts1`` echoed. Everything the frame produced was sent before this reply.

So a controller loop is: read telemetry → send setpoints → send TIMESYNC(tc1=0) → read until the
TIMESYNC reply with its ``ts1`` arrives → repeat. Nothing advances otherwise (not even the guided
timeout or the GCS failsafe, which run on simulated time), and with the same seed the run is the
same whatever the machine's load. The lockstep TIMESYNC request and its reply bypass link fault
injection (loss, latency, outage), so faults cannot deadlock the clock; in lockstep a full
PARAM_REQUEST_LIST is answered at once; a new client (or UDP peer) gets one HEARTBEAT on its first
packet so it can discover the vehicle while time is frozen. Outside lockstep, TIMESYNC requests are
answered immediately with ``tc1`` = simulated time in ns, and the vehicle sends its own TIMESYNC
(``tc1 = 0``) every 10 simulated seconds, as ArduPilot does.

Faults
------
SIM_* parameters (settable at run time with PARAM_SET) and the matching CLI flags; windows are in
simulated seconds since boot:

- link: SIM_MAV_LOSS_OUT / SIM_MAV_LOSS_IN (``--loss-out`` / ``--loss-in`` %), SIM_MAV_LAT_MS and
  SIM_MAV_JIT_MS (``--latency-ms`` / ``--jitter-ms``, simulated ms), SIM_MAV_DUP_PCT (``--dup``),
  SIM_MAV_CORR_PCT (``--corrupt``: one bit flipped per frame, so the receiver's CRC fails),
  SIM_MAV_OUTAGE_T/D (``--outage START,DUR``: nothing either way);
- GPS: SIM_GPS_DROP_T/D/TYP (``--gps-dropout START,DUR[,silent]``: fix_type 1 NO_FIX, or no
  GPS_RAW_INT at all), SIM_GPS_GLT_T/D/N/E (``--gps-glitch START,DUR,N_M,E_M``: the raw fix jumps),
  SIM_GPS_BAD_T/D/KIND (``--gps-bad START,DUR,KIND``) and SIM_GPS_BAD_PCT (``--gps-bad-pct``), kinds
  1 lat/lon INT32_MAX with eph/epv/vel/cog UINT16_MAX, 2 fix_type 2, 3 time_usec 1 s backwards,
  4 fix_type 0; ArduPilot's own SIM_GPS1_ENABLE (0: no GPS) and SIM_GPS1_GLTCH_X/Y (degrees);
- the window flags are repeatable: the first window of each kind is its SIM_* parameters, the
  others are extra windows;
- disturbance: SIM_DIST_ENABLE (``--no-disturbance``), SIM_DIST_PERIOD (s), SIM_DIST_SIGMA and
  SIM_DIST_CLIP (deg), SIM_DIST_T_OVR (``--true-t``; < 0 follows the schedule);
- GPS: SIM_GPS1_HZ (``--gps-hz``), SIM_GPS1_HSIGMA (``--gps-sigma``, m), SIM_GPS1_VERR_X/Y (m/s);
  SIM_SPEEDUP changes the speed-up at run time; SIM_TIDE_DIR/SPEED add a current (boat, armed).

Physics
-------
USV: thrust 0..35 N from the speed controller through an engine swivelling ±90°, quadratic hull
drag (35 N ↔ 2.5 m/s), mass, yaw rate ≤ yaw_rate_max; in a disturbed period the wave/current drift
field crabs the hull so the ground track is the heading rotated by θ. Rover: differential drive,
speed lag, yaw-rate limit; the adversarial wheel-torque controller makes the wheels slip sideways by
the same rotation. Heading, compass and ATTITUDE are not affected, only GPS sees it. On a guided
timeout the rover stops and the boat loiters (LOIT_RADIUS). Pure functions in :mod:`sitl.physics`.

Modules: :mod:`~sitl.physics` and :mod:`~sitl.disturbance` (pure), :mod:`~sitl.autopilot` (Rover's
state machine on simulated time), :mod:`~sitl.vehicle` (the tick), :mod:`~sitl.telemetry`,
:mod:`~sitl.streams`, :mod:`~sitl.params`, :mod:`~sitl.missionproto`, :mod:`~sitl.faults`,
:mod:`~sitl.links`, :mod:`~sitl.signing`, :mod:`~sitl.server` (the loop and the output side),
:mod:`~sitl.handlers` (the input side), :mod:`~sitl.testing` (spawn one in tests; a small pymavlink GCS).
"""
