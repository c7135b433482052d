"""propanom-console: the live web console and the Foxglove bridge, as one ROS 2 node.

The node subscribes the graph's topics with ``raw=True`` and hands each message's CDR bytes to
the console model (one append) and to the Foxglove bridge (one call into foxglove-sdk, skipped
while no Foxglove client subscribes): a subscription callback does nothing else. Its
subscriptions are keep-last: a console that falls behind skips samples itself and never
holds a source back.
``propanom-pipeline --console`` runs it as a process of its own beside the graph
(:class:`ConsoleProcess`), so that none of it runs on the graph's executor or interpreter.
Decoding, the page's rows and every WebSocket live on the web server's own thread and event
loop (:mod:`propanom_console.server`). (The graph's own readers are reliable and keep-all,
docs/graph.md "Start order and flow control".)

``propanom-console --bag BAG`` serves a recorded bag after the fact (no ROS graph): the whole
run at once, with the page's timeline to scrub through it.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node

from propanom_console.model import TOPICS as CONSOLE_TOPICS
from propanom_console.model import ConsoleModel, load_messages
from propanom_console.server import ConsoleServer, needs_token, new_token
from propanom_sim.cli import Parser, run_main
from propanom_sim.ros import interfaces, rosnode


class ConsoleNode(Node):
    """Serves the page (``host``:``port``) and the Foxglove bridge (``foxglove_port``)."""

    def __init__(self, **kwargs: Any) -> None:
        # Every entity of a node is in the wait set the executor rebuilds at each turn: the
        # console's parameters are read-only, so it serves no parameter services (6 fewer).
        kwargs.setdefault("start_parameter_services", False)
        super().__init__("propanom_console", **kwargs)
        self.diagnostics = rosnode.Diagnostics(self, "web console")
        host = rosnode.declare(
            self,
            "host",
            "127.0.0.1",
            rosnode.str_param(
                "address the page is served on; beyond loopback it takes a token",
                read_only=True,
            ),
        )
        port = rosnode.declare(
            self,
            "port",
            8080,
            rosnode.int_param("HTTP port of the page (0: any free port)", 0, 65535, True),
        )
        token = rosnode.declare(
            self,
            "token",
            "",
            rosnode.str_param(
                "token every request must carry (generated and printed when host is beyond "
                "loopback and none is given)",
                read_only=True,
            ),
        )
        use_foxglove = rosnode.declare(
            self,
            "foxglove",
            True,
            rosnode.bool_param("serve the graph's topics to Foxglove/Lichtblick", True),
        )
        foxglove_port = rosnode.declare(
            self,
            "foxglove_port",
            8765,
            rosnode.int_param(
                "port of the Foxglove WebSocket server on 127.0.0.1 (0: any free port)",
                0,
                65535,
                True,
            ),
        )
        self.model = ConsoleModel()
        self.token_generated = False
        if needs_token(host) and not token:
            token = new_token()
            self.token_generated = True
        self.server: ConsoleServer | None = None
        self.url: str | None = None
        self.bridge = None
        problems = []
        try:
            self.server = ConsoleServer(self.model, host=host, port=port, token=token or None)
            self.url = self.server.start()
        except (OSError, ValueError, TimeoutError) as exc:
            self.server = None
            problems.append(f"cannot serve the page on {host}:{port}: {exc}")
        # Topics only Foxglove shows are subscribed while a Foxglove client subscribes them
        # (checked twice a second): an entity less per topic in the executor's wait set.
        self._foxglove_only = {t.name: t for t in interfaces.TOPICS if t not in CONSOLE_TOPICS}
        self._foxglove_subs: dict[str, Any] = {}
        if use_foxglove:
            from propanom_console.foxglove_bridge import FoxgloveBridge

            try:
                topics = [*CONSOLE_TOPICS, *self._foxglove_only.values()]
                self.bridge = FoxgloveBridge(topics, port=foxglove_port)
            except Exception as exc:  # foxglove-sdk raises its own errors (port taken)
                problems.append(f"no Foxglove bridge on port {foxglove_port}: {exc}")
        for topic in CONSOLE_TOPICS:
            self._subscribe(topic, to_page=True)
        self._started = time.monotonic()
        self.create_timer(0.5, self._report)
        if problems:
            self.diagnostics.update(rosnode.ERROR, "; ".join(problems))
        else:
            self.diagnostics.update(rosnode.OK, f"serving {self.public_url}")
        self._report()

    @property
    def public_url(self) -> str:
        """The page's URL without its token (for logs and /diagnostics)."""
        return (self.url or "").split("?", 1)[0]

    def _subscribe(self, topic: interfaces.Topic, to_page: bool) -> Any:
        return self.create_subscription(
            topic.msg_class(),
            topic.name,
            self._forward(topic.name, to_page),
            topic.qos.to_rclpy(),  # keep-last: the console never holds a source back
            raw=True,
        )

    def _sync_foxglove(self) -> None:
        """Subscribe the Foxglove-only topics that a Foxglove client wants, and only those."""
        if self.bridge is None:
            return
        for name, topic in self._foxglove_only.items():
            want, have = self.bridge.subscribed(name), name in self._foxglove_subs
            if want and not have:
                self._foxglove_subs[name] = self._subscribe(topic, to_page=False)
            elif have and not want:
                self.destroy_subscription(self._foxglove_subs.pop(name))

    def _forward(self, name: str, to_page: bool):
        submit = self.model.submit if to_page else None
        bridge = self.bridge

        def on_message(raw: bytes) -> None:
            if submit is not None:
                submit(name, raw)
            if bridge is not None:
                bridge.log(name, raw)

        return on_message

    def _report(self) -> None:
        self._sync_foxglove()
        m = self.model
        values: dict[str, Any] = {
            "url": self.public_url,
            "messages_received": sum(m.received.values()),
            "pending": m.pending,
            "dropped": m.dropped,
            "errors": m.errors,
            "last_error": m.last_error,
        }
        if self.server is not None:
            values.update(
                clients=self.server.clients,
                sent=self.server.sent,
                closed_slow=self.server.closed_slow,
                decode_s=f"{self.server.process_s:.3f}",
            )
        if self.bridge is not None:
            values.update(foxglove=self.bridge.url, foxglove_forwarded=self.bridge.forwarded)
        self.diagnostics.set_values(**values)

    def exit_counts(self) -> str:
        """What went in and out (logged when the node exits)."""
        sent = self.server.sent if self.server is not None else 0
        return f"{sum(self.model.received.values())} messages received, {sent} page updates sent"

    def destroy_node(self) -> None:
        if self.server is not None:
            self.server.stop()
        if self.bridge is not None:
            self.bridge.stop()
        super().destroy_node()


#: The console process runs at a lower CPU priority than the graph it shows (``nice``): on a
#: machine whose cores the graph fills, the view falls behind and skips, the graph does not.
VIEWER_NICE = ("nice", "-n", "10")
#: After the page's URL, how long the start waits for the Foxglove bridge's line, s.
FOXGLOVE_LINE_S = 2.0


class ConsoleProcess:
    """``propanom-console`` in a process of its own beside a one-process graph
    (``propanom-pipeline --console``).

    Its decoding, page rows and WebSockets then hold neither the graph's executor nor its
    interpreter lock: the graph pays one more DDS reader per topic and nothing else (docs/
    graph.md "Live view", measured by bench/bench_console.py). It joins the graph's ROS
    domain; the ``--ros-args`` sections of ``ros_args`` (the graph's command line) and
    ``parameters`` set its parameters.
    Starting waits (``start_timeout_s``) until the child has said where the page is; its
    later output goes on to this process's stderr.
    """

    def __init__(
        self,
        domain_id: int,
        ros_args: Sequence[str] = (),
        start_timeout_s: float = 60.0,
        **parameters: Any,
    ) -> None:
        args = [*VIEWER_NICE, sys.executable, "-m", "propanom_console.node"]
        args += ros_sections(ros_args)
        args.append("--ros-args")
        for name, value in parameters.items():
            value = str(value).lower() if isinstance(value, bool) else value
            args += ["-p", f"{name}:={value}"]
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1")
        self.url: str | None = None
        self.foxglove_url: str | None = None
        self.errors: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._process = subprocess.Popen(
            args,
            env=env,
            stdin=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
        self._reader = threading.Thread(target=self._read, name="console-stderr", daemon=True)
        self._reader.start()
        try:
            self._wait_started(start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _read(self) -> None:
        assert self._process.stderr is not None
        for line in self._process.stderr:
            self._lines.put(line)
        self._lines.put(None)

    def _wait_started(self, timeout_s: float) -> None:
        """Read the child's start lines (:func:`say`) until the page's URL or an error, then
        for a moment more the Foxglove bridge's (none comes with ``foxglove:=false``, which
        ``--ros-args`` may set); forward what it prints."""
        deadline = time.monotonic() + timeout_s
        while self.foxglove_url is None:
            try:
                line = self._lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                if self.url is None:
                    raise TimeoutError(
                        f"propanom-console did not start in {timeout_s:.0f} s"
                    ) from None
                break
            if line is None:
                code = self._process.wait()
                raise RuntimeError(f"propanom-console exited ({code}) before serving the page")
            print(line, end="", file=sys.stderr, flush=True)
            if line.startswith("console: http"):
                self.url = line.split(" ", 1)[1].strip()
                deadline = min(deadline, time.monotonic() + FOXGLOVE_LINE_S)
            elif line.startswith("foxglove: "):
                self.foxglove_url = line.split(" ", 1)[1].strip()
            elif line.startswith("console: error: "):
                self.errors.append(line.split(": ", 2)[2].strip())
                if self.url is None:
                    break
        threading.Thread(target=self._forward, name="console-log", daemon=True).start()

    def _forward(self) -> None:
        while (line := self._lines.get()) is not None:
            print(line, end="", file=sys.stderr, flush=True)

    def close(self, timeout_s: float = 4.0) -> int:
        """Stop the child as Ctrl-C does (SIGINT), then SIGKILL past ``timeout_s``; its exit
        status."""
        if self._process.poll() is None:
            self._process.send_signal(signal.SIGINT)
            try:
                self._process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._reader.join(timeout=2.0)
        if not self._reader.is_alive() and self._process.stderr is not None:
            self._process.stderr.close()
        return self._process.returncode


def _die_with_parent() -> None:
    """In the child before it runs: a SIGINT (its Ctrl-C) when the parent dies, however it
    dies (Linux ``PR_SET_PDEATHSIG``), so no console outlives its graph holding the ports."""
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGINT))


def ros_sections(argv: Sequence[str]) -> list[str]:
    """The ``--ros-args ... [--]`` sections of a command line, without the rest."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
        elif arg == "--" and inside:
            inside = False
        elif not inside:
            continue
        out.append(arg)
    if inside:
        out.append("--")
    return out


def attach(pipeline: Any, ros_args: Sequence[str] = (), **parameters: Any) -> ConsoleProcess:
    """Start a console process beside a :class:`propanom_classify.app.pipeline.Pipeline`, on its
    ROS domain, which the graph's source waits for and which closes with the pipeline."""
    process = ConsoleProcess(pipeline.context.get_domain_id(), ros_args, **parameters)
    pipeline.expect_subscriber()
    pipeline.close_with(process.close)
    return process


def say(node: ConsoleNode) -> None:
    if node.url:
        print(f"console: {node.url}", file=sys.stderr, flush=True)
        if node.token_generated:
            print("console: token generated for this run (it is in the URL)", file=sys.stderr)
    if node.bridge is not None:
        print(f"foxglove: {node.bridge.url}", file=sys.stderr, flush=True)
    if node.diagnostics.level >= rosnode.ERROR:
        print(f"console: error: {node.diagnostics.message}", file=sys.stderr, flush=True)


def bag_messages(path: Path, model: ConsoleModel):
    """(topic, CDR bytes, bag time ns) of the console's topics in a bag, in time order; a
    topic recorded with an older definition than the installed one decodes with the bag's.

    Raises :class:`propanom_sim.bag.bags.BagError` (a ValueError naming the bag) for a bag that
    cannot be opened or read.
    """
    from propanom_console.codec import StreamDecoder
    from propanom_console.model import STREAMS
    from propanom_sim.bag import bags

    path = Path(path)
    wanted = {t.name for t in CONSOLE_TOPICS}
    reader = bags.open_reader(path)
    try:
        connections = [c for c in reader.connections if c.topic in wanted]
        for conn in connections:
            if conn.topic in STREAMS:
                definition = getattr(conn.msgdef, "data", "") or ""
                try:
                    store = interfaces.decoding_typestore(conn.msgtype, definition)
                except ValueError as exc:
                    raise bags.BagError(f"{path}: {conn.topic}: {exc}") from None
                if store is not interfaces.typestore():
                    model.decoders[conn.topic] = StreamDecoder(conn.msgtype, store)
        try:
            for conn, timestamp, raw in reader.messages(connections=connections):
                yield conn.topic, bytes(raw), int(timestamp)
        except Exception as exc:  # rosbags raises its own errors for a damaged bag
            raise bags.unreadable(path, exc, "corrupt or truncated bag") from exc
    finally:
        reader.close()


def serve_bag(path: Path, host: str, port: int, token: str | None, trial: str | None) -> int:
    """``propanom-console --bag BAG``: the bag's run on the page until Ctrl-C or SIGTERM.

    Raises ValueError (a bag it cannot read or show, no such run) or OSError (the page
    cannot be served); :func:`main` prints it.
    """
    model = ConsoleModel()
    n = load_messages(model, bag_messages(path, model))
    if trial is not None:
        if trial not in model.runs:
            known = ", ".join(model.runs) or "none"
            raise ValueError(f"no run {trial!r} (runs: {known})")
        model.current = model.runs[trial]
    if model.current is None:
        raise ValueError(f"{path}: no propanom telemetry")
    server = ConsoleServer(model, host=host, port=port, token=token, title=f"bag {path}")
    try:
        url = server.start()
    except (OSError, ValueError) as exc:
        raise OSError(f"cannot serve on {host}:{port}: {exc}") from exc
    run = model.current
    print(f"{path}: {n} messages, run {run.trial_id} ({run.rows['sensors']} samples)")
    print(f"console: {url}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


def main(args: Sequence[str] | None = None) -> int:
    """``propanom-console [--host H] [--port P] [--token T] [--no-foxglove] [--bag BAG]``."""
    from rclpy.parameter import Parameter
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    parser = Parser(prog="propanom-console", description=__doc__.split("\n")[0].split(": ", 1)[-1])
    parser.add_argument("--host", help="serve on this address (beyond loopback: a token)")
    parser.add_argument("--port", type=int, help="HTTP port of the page (default 8080)")
    parser.add_argument("--token", help="the token to require (default: generated if needed)")
    parser.add_argument("--no-foxglove", action="store_true", help="no Foxglove bridge")
    parser.add_argument("--foxglove-port", type=int, help="Foxglove bridge port (default 8765)")
    parser.add_argument("--bag", type=Path, help="serve this recorded bag (no ROS graph)")
    parser.add_argument("--trial", help="with --bag: the run to show (default: the last)")
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    for name in ("port", "foxglove_port"):
        value = getattr(opts, name)
        if value is not None and not 0 <= value <= 65535:
            parser.error(f"--{name.replace('_', '-')} must be 0..65535")
    if opts.bag is not None:
        host = opts.host or "127.0.0.1"
        token = opts.token or (new_token() if needs_token(host) else None)
        port = 8080 if opts.port is None else opts.port
        return run_main(
            "propanom-console", lambda: serve_bag(opts.bag, host, port, token, opts.trial)
        )
    given = {
        "host": opts.host,
        "port": opts.port,
        "token": opts.token,
        "foxglove": False if opts.no_foxglove else None,
        "foxglove_port": opts.foxglove_port,
    }
    overrides = [Parameter(k, value=v) for k, v in given.items() if v is not None]

    def make() -> ConsoleNode:
        node = ConsoleNode(parameter_overrides=overrides)
        say(node)
        return node

    return rosnode.spin(make, argv)


if __name__ == "__main__":
    sys.exit(main())
