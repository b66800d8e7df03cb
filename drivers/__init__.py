"""Device drivers: the stage and sensor interfaces, their codecs and real backends.

Nothing here imports ``sim_backends``: the switch between real, simulated and
mock devices is the application's (``sail_rig.rig.make_stage``).
"""
