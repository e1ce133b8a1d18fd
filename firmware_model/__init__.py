"""Fixed-point, allocation-free encoder path as it would run on a chip (DESIGN §3).

Not built yet: nothing here is used by the agent. See the project's open issues.
"""
