"""The capacity study and the fast path: lockstep link and network simulators and the generated
grid network."""
