"""The patient's screen: a display-only page facing the patient (``/display/{rig_id}``).

``capability`` issues and checks the display-only capability (HMAC-signed, one rig's display
stream, expiring, revoked by unpairing) and its pairing codes; ``progress`` counts the
repetitions and the time left from the stream; ``router`` pairs, unpairs and streams.
"""
