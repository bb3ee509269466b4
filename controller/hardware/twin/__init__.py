"""The simulated twins of the rig's devices (the hardware-in-the-loop bench): CiA 402
drives as canopen local nodes on python-can's virtual bus and a Net F/T on 127.0.0.1,
driven by the product's own plant and patient models."""
