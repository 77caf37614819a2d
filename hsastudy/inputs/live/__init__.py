"""Live device input: a lab's device bridge over UDP, paced at the protocol's Δt.

- `wire`: the datagram format (the contract with a bridge) and the device address
- `source`: the real-time input source (`LiveInput`) and the process's real-time scheduling
- `fake`: a stand-in device (the reference bridge; rehearsals and tests)
- `check`: measuring a bridge before a session (rate, loss, round trip)
"""

from hsastudy.inputs.live.source import LinkStats, LiveInput, realtime
from hsastudy.inputs.live.wire import parse_url

__all__ = ["LinkStats", "LiveInput", "parse_url", "realtime"]
