"""The desired hand paths (circle, line, figure-eight, …) and their limits: pure geometry
below the wire schema, the simulator, the runtime and the server, which all describe,
check or follow an exercise by them."""
