"""Serving (SPEC 6, issue 11): the chunk policy on a server, the fast loop next to the robot.

    server.py     PolicyServer: any chunk policy behind openpi's websocket protocol
                  (fawam.runtime.protocol), one policy state per connection, GET /healthz, API key,
                  maximum message size, every request checked
    command.py    `fawam serve`: a checkpoint or scripted policy, the metadata sent on connect

The robot side is the runtime's: fawam.runtime.remote.RemotePolicy is a chunk policy that asks the
server, so the 120 Hz filter, the corrector and the safety layer run locally in ControlLoop.
"""
