"""SIGINT/SIGTERM handling for every phase of a run, and the numba compile watch.

One policy, three mechanisms:

* **In the time loop** a signal is a stop request (:attr:`State.stop_requested`), honoured
  at the end of the step: outputs closed, a checkpoint written, the run resumable.
* **While numba compiles** (seconds to tens of seconds on a cold cache) the step would end
  only once compilation ends, and an exception raised inside numba's compiler can leave its
  locks and thread pool unusable (seen: the exit hung). So the handler only records the
  stop, and **a watchdog thread** (:func:`install_watchdog`, started by the command line)
  ends the process if numba is still compiling :data:`HARD_EXIT_AFTER` seconds after the
  signal: it runs the registered last words (``run.json`` marked interrupted) and exits with
  status 4. Nothing of the step was saved; the run resumes from its last checkpoint, or from
  the start. The watchdog also wakes while the main thread runs native code (LLVM holds no
  GIL), through :func:`signal.set_wakeup_fd`.

:class:`CompileWatch` is a numba event listener (``numba:compile`` fires only on a cache
miss, never when a compiled function is loaded from the on-disk cache), so the compile
notice is printed when, and only when, something is compiled.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

#: seconds the watchdog waits for the main thread to handle a signal before exiting itself
HARD_EXIT_AFTER = 1.2
#: numba counts as still compiling this long after its last compile event (a cold first
#: step compiles one function after the other, with short gaps in between)
IDLE_AFTER = 0.5
EXIT_INTERRUPTED = 4

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Phase:
    """What the process is doing, as the signal handlers and the watchdog need to know."""

    def __init__(self):
        self.compiling = 0  # depth of numba compilations in progress
        self.last_compile = -1e9  # time.monotonic() of the last compile event
        self.handled = 0  # signals the main thread's Python handlers have seen
        self.last_words: list = []  # callables run before a hard exit (write run.json)
        self.notice = None  # callable(text) for the compile notice, or None
        self.noticed = False
        self.swallowed: str | None = None  # a signal whose KeyboardInterrupt Python dropped

    def hard_exit_allowed(self) -> bool:
        """Only while numba compiles: elsewhere the handlers act within the 2 s (and a hard
        exit could cut a file being written)."""
        return self.compiling > 0 or time.monotonic() - self.last_compile < IDLE_AFTER


PHASE = _Phase()


# --- the compile watch ---------------------------------------------------------------------

_watch_installed = False


def watch_compilation() -> None:
    """Install (once per process) the numba listener that tracks compilations."""
    global _watch_installed
    if _watch_installed:
        return
    from numba.core import event

    class CompileWatch(event.Listener):
        """Counts ``numba:compile`` events (cache misses only) and prints the notice once."""

        def on_start(self, ev):
            PHASE.compiling += 1
            PHASE.last_compile = time.monotonic()
            if PHASE.notice is not None and not PHASE.noticed:
                PHASE.noticed = True
                PHASE.notice("compiling kernels (first run only; cached afterwards)")

        def on_end(self, ev):
            PHASE.compiling = max(0, PHASE.compiling - 1)
            PHASE.last_compile = time.monotonic()

    event.register("numba:compile", CompileWatch())
    _watch_installed = True


@contextlib.contextmanager
def compile_notice(notice):
    """Print ``notice(text)`` once if numba compiles anything inside the block."""
    watch_compilation()
    if notice is PHASE.notice:  # nested in a block with the same notice: said once overall
        yield
        return
    old, old_noticed = PHASE.notice, PHASE.noticed
    PHASE.notice, PHASE.noticed = notice, False
    try:
        yield
    finally:
        PHASE.notice, PHASE.noticed = old, old_noticed


# --- handlers -------------------------------------------------------------------------------

def _install(handler) -> dict:
    old = {}
    if threading.current_thread() is not threading.main_thread():
        return old
    for sig in _SIGNALS:
        with contextlib.suppress(ValueError, OSError):
            old[sig] = signal.signal(sig, handler)
    return old


def _restore(old: dict) -> None:
    for sig, h in old.items():
        with contextlib.suppress(ValueError, OSError):
            signal.signal(sig, h)


def seen_signal() -> None:
    """Tell the watchdog that a Python handler has taken the signal (every handler calls it)."""
    PHASE.handled += 1


def wrapped_interrupt(exc: BaseException | None) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt behind ``exc`` (itself, or along its causes and contexts), or
    None. A signal's KeyboardInterrupt can surface as another exception: Python 3.11 turns
    one raised while a class is created (in a descriptor's ``__set_name__``, e.g. a tool's
    ``Param``) into a RuntimeError, which a plugin loader would report as the plugin's
    error; callers that catch Exception re-raise what this finds."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def reraise_wrapped(exc: BaseException) -> None:
    """Raise the KeyboardInterrupt behind ``exc`` (:func:`wrapped_interrupt`), if any: for
    callers that catch Exception and would report a signal as their own error."""
    interrupt = wrapped_interrupt(exc)
    if interrupt is not None:
        raise interrupt from None


@contextlib.contextmanager
def unraisable_interrupts():
    """Inside the block, a KeyboardInterrupt that Python cannot raise (the signal arrived
    while a ``__del__`` or a weakref callback ran, e.g. importlib's module-lock callback during
    start-up: CPython prints "Exception ignored in ..." and goes on) is kept, silently, in
    ``PHASE.swallowed``; :func:`raise_swallowed` raises it where the work can stop (the
    start of a time loop, the end of a command). Other unraisable errors go to the hook
    before."""
    before = sys.unraisablehook

    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            args = getattr(unraisable.exc_value, "args", ())
            PHASE.swallowed = str(args[0]) if args else "SIGINT"
            return
        before(unraisable)

    sys.unraisablehook = hook
    PHASE.swallowed = None
    try:
        yield
    finally:
        sys.unraisablehook = before
        PHASE.swallowed = None


def raise_swallowed() -> None:
    """Raise the KeyboardInterrupt of a signal Python dropped (see
    :func:`unraisable_interrupts`), once."""
    name, PHASE.swallowed = PHASE.swallowed, None
    if name is not None:
        raise KeyboardInterrupt(name)


def immediate_handler(signum, frame):
    """Outside a time loop: stop now (the command line turns this into exit status 4); while
    numba compiles, the watchdog ends the process instead (an exception raised inside
    numba's compiler can leave its locks and thread pool unusable: seen to hang the exit)."""
    seen_signal()
    if PHASE.compiling:
        return
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def graceful_interrupts(state):
    """In a time loop: a signal becomes ``state.stop_requested`` (honoured at the end of the
    step), or an immediate KeyboardInterrupt on a second signal (not while numba compiles:
    the watchdog ends the process then)."""
    def handler(signum, frame):
        seen_signal()
        name = signal.Signals(signum).name
        if state.stop_requested and not PHASE.compiling:
            raise KeyboardInterrupt(name)
        state.stop_requested = name  # while compiling: the watchdog ends it if need be

    raise_swallowed()  # a signal of the start-up that Python dropped: stop before stepping
    old = _install(handler)
    try:
        yield
    finally:
        _restore(old)


@contextlib.contextmanager
def deferred_signals():
    """SIGINT/SIGTERM wait until the block is done (bookkeeping files are written whole);
    yields a list that receives the names of the signals that arrived."""
    pending: list[str] = []

    def handler(signum, frame):
        seen_signal()
        pending.append(signal.Signals(signum).name)

    old = _install(handler)
    try:
        yield pending
    finally:
        _restore(old)


@contextlib.contextmanager
def last_words(callback):
    """Register ``callback(signal_name)`` to run if the watchdog has to end the process; the
    text it returns ends the process's last line (where to resume)."""
    PHASE.last_words.append(callback)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            PHASE.last_words.remove(callback)


# --- the watchdog ---------------------------------------------------------------------------

_watchdog: threading.Thread | None = None


def install_watchdog() -> None:
    """Start (once) the thread that ends the process when a signal is not handled in time.

    Uses :func:`signal.set_wakeup_fd`: the interpreter's C-level handler writes the signal
    number to a pipe even while the main thread runs native code, and this thread, blocked
    on the pipe, wakes at once.
    """
    global _watchdog
    if _watchdog is not None or threading.current_thread() is not threading.main_thread():
        return
    rfd, wfd = os.pipe()
    os.set_blocking(wfd, False)
    try:
        signal.set_wakeup_fd(wfd, warn_on_full_buffer=False)
    except (ValueError, OSError):
        os.close(rfd)
        os.close(wfd)
        return
    _watchdog = threading.Thread(target=_watch, args=(rfd,), name="pipesph-interrupts",
                                 daemon=True)
    _watchdog.start()


def _watch(rfd: int) -> None:
    """Wait for a signal; from then on, end the process whenever numba has been compiling for
    :data:`HARD_EXIT_AFTER` seconds since the signal (the stop it asked for waits for the
    step's end, and a cold step's compilation can take a minute). Runs until the process
    ends; it only reads a flag and sleeps."""
    try:
        data = b""
        while not any(b in (int(s) for s in _SIGNALS) for b in data):
            data = os.read(rfd, 64)
            if not data:
                return
    except OSError:
        return
    name = signal.Signals([b for b in data if b in (int(s) for s in _SIGNALS)][-1]).name
    deadline = time.monotonic() + HARD_EXIT_AFTER
    while True:
        time.sleep(0.05)
        if time.monotonic() >= deadline and PHASE.hard_exit_allowed():
            _hard_exit(name)


def _hard_exit(name: str) -> None:
    hint = ""
    for callback in list(PHASE.last_words):
        with contextlib.suppress(Exception):
            hint = callback(name) or hint
    with contextlib.suppress(Exception):
        sys.stderr.write(f"\npipesph: interrupted by {name} while numba compiled{hint}\n")
        sys.stderr.flush()
    os._exit(EXIT_INTERRUPTED)
