"""The bundled autopilot emulator: behaves like ArduPilot Rover (boat or rover frame) on the wire.

It simulates the vehicle physics and the time-varying disturbances of the paper, and talks to any
controller only over MAVLink. It never imports the controller, the estimators or the planners;
pure shared helpers (schedules, geodesy, profiles) are fine.
"""
