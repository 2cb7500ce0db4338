"""Real robots behind the runtime's robot interface (fawam.runtime.robot.Robot).

    franka/     a Franka FR3 / Panda through franky-control (the `franka` extra)
"""
