"""Real rigs: the rig file, CiA 402 drives on CANopen, the force sensor, and their
simulated twins (the hardware-in-the-loop bench). Above the drivers, units and frames are
the runtime's (:class:`controller.runtime.rig.HardwareRig`)."""
