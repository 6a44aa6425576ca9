"""The transport's two ways of handing over what arrives: the inbox that the loop drains, and a
direct session's handler that runs where Zenoh delivers (a lockstep robot's turns)."""

from __future__ import annotations

import threading
import time

from conftest import wait_for
from orchestrator.run.processes import free_ports
from protocol.session.transport import LivelinessChange, Sample, Transport, session_config
from protocol.wire.messages import new_run_key



def test_a_direct_session_hands_samples_over_in_zenohs_thread_and_liveliness_to_the_loop(
        ) -> None:
    port, = free_ports(1)
    key = new_run_key()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Transport(session_config([endpoint], []), key, direct=True) as receiver, \
            Transport(session_config([], [endpoint]), key) as sender:
        receiver.subscribe("t/data", "data")
        receiver.watch_liveliness("t/alive/*")

        def probed() -> bool:             # until the subscription has reached the sender
            sender.session.put("t/data", b"probe")
            return receiver.poll(0.05) is not None
        wait_for(probed, what="subscribed")
        while receiver.poll(0.2) is not None:
            pass
        sender.session.put("t/data", b"1")
        wait_for(lambda: not receiver.inbox.empty(), what="the first sample queued")
        seen: list[tuple[str, bytes | bool, str]] = []

        def handler(item: Sample | LivelinessChange) -> None:
            what = item.payload if isinstance(item, Sample) else item.alive
            seen.append((type(item).__name__, what, threading.current_thread().name))

        receiver.deliver_to(handler)
        # what was queued first, in the caller's thread
        assert seen == [("Sample", b"1", threading.current_thread().name)]
        token = sender.session.liveliness().declare_token("t/alive/x")
        for i in range(2, 5):
            sender.session.put("t/data", str(i).encode())
        wait_for(lambda: len(seen) == 4, what="the samples handed over")
        assert [payload for _, payload, _ in seen] == [b"1", b"2", b"3", b"4"]
        assert all(thread != threading.current_thread().name for _, _, thread in seen[1:])
        # a liveliness change is never the handler's: the loop takes it from the inbox
        change = receiver.poll(5.0)
        assert change == LivelinessChange("t/alive/x", True)
        token.undeclare()
        assert receiver.poll(5.0) == LivelinessChange("t/alive/x", False)
        assert all(kind == "Sample" for kind, _, _ in seen)
        receiver.deliver_to(None)
        sender.session.put("t/data", b"5")
        item = receiver.poll(5.0)         # back to the inbox
        assert isinstance(item, Sample) and item.payload == b"5" and len(seen) == 4


def test_a_stop_signal_during_close_does_not_leave_the_session_open() -> None:
    """A fleet process whose parent dies is sent SIGTERM, possibly while it is closing its
    session already: the signal raised KeyboardInterrupt inside Zenoh's close, the session
    stayed half open and the process could not exit (seen as a robot lingering 3 s)."""
    import os
    import signal

    from protocol.shell import interrupt_on_signals
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    interrupt_on_signals()
    try:
        port, = free_ports(1)
        transport = Transport(session_config([f"tcp/127.0.0.1:{port}"], []), new_run_key())
        transport.subscribe("t/data", "data")
        session_close = transport.session.close

        class Session:                  # the real session, signalled as its close begins
            def is_closed(self) -> bool:
                return False

            def close(self) -> None:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)      # the handler runs here, at the next bytecode
                session_close()
        real = transport.session
        transport.session = Session()  # type: ignore[assignment]
        try:
            transport.close()
        except KeyboardInterrupt:       # (caught: it would end the whole test session)
            raise AssertionError("the stop signal interrupted the close") from None
        assert real.is_closed()
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN    # restored
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
