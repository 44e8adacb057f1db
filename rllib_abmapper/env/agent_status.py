"""Agent status codes: the values of `GridWorld.status`, which the renderer draws.

An agent is active until it reaches its goal or its step budget runs out; either way it is then
finished for the rest of the episode (SPEC section 2).
"""

from __future__ import annotations

ACTIVE, REACHED, TIMED_OUT = 0, 1, 2

#: Every status code, in code order.
STATUSES = (ACTIVE, REACHED, TIMED_OUT)
