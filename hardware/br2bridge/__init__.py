"""br2bridge: the program beside the BR² arm's pressure regulators (on the NI myRIO).

It owns the DAC, speaks the wire protocol of ``protocol.py`` over ZeroMQ or a serial line, and
keeps the arm safe on its own: limits in kPa and volts, a heartbeat watchdog, vent on exit,
latched faults. Standard library plus pyzmq or pyserial only; Python >= 3.7.
Run: ``python -m br2bridge --backend sim --zmq tcp://127.0.0.1:5555``.
"""

__version__ = "0.3.0"
"""Released with br2lab, whose wheel carries this package too: the same number (tests/deploy)."""
