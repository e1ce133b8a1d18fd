"""Reserved for the firmware model: the event-driven GASSOM encoder in fixed point.

Nothing here yet, and nothing in the agent uses it. A later issue builds, in this package, the
encoder as it would run on a chip: event-driven (work per event, not per frame), integer state
of fixed size, int8/int16 weights with int32 accumulators, decay by shift or table, and no
allocation while it runs, checked against the floating-point encoder of ``aec_events``.
"""
