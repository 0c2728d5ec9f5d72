"""``formation_run``: one ``formation-run`` over DDS (loopback, a private domain) from a test,
with its bag, exit code, output and evaluation.

The run is a child process in its own session; whatever way the call ends (finished, timeout,
an exception or Ctrl-C in the test), no process of it is left behind.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from sim_world.testing.env import BIN, private_env
from sim_world.testing.processes import stop_process

DEFAULT_WINDOW = "steady"     # the last 40 % of the run, as in formation-run's summary
STOP_GRACE = 30.0             # s after formation-run's own --timeout before it is stopped


def option_args(overrides: Mapping[str, Any]) -> list[str]:
    """``formation-run`` options of keyword overrides: ``t_end=2.0`` -> ``--t-end 2.0``,
    ``markers=False`` -> ``--no-markers``, ``quiet=True`` -> ``--quiet``, None -> nothing."""
    out: list[str] = []
    for key, value in overrides.items():
        flag = "--" + key.replace("_", "-")
        if value is None:
            continue
        if value is True:
            out.append(flag)
        elif value is False:
            out.append("--no-" + key.replace("_", "-"))
        else:
            out += [flag, str(value)]
    return out


def _value(args: list[str], flag: str) -> str | None:
    """Value of ``flag`` in ``args`` (``--flag V`` or ``--flag=V``; the last one wins)."""
    found = None
    for i, arg in enumerate(args):
        if arg == flag and i + 1 < len(args):
            found = args[i + 1]
        elif arg.startswith(flag + "="):
            found = arg.split("=", 1)[1]
    return found


def _has(args: list[str], flag: str) -> bool:
    return any(a == flag or a.startswith(flag + "=") for a in args)


def _default_name(scenario: str | os.PathLike | Mapping) -> str:
    if isinstance(scenario, Mapping):
        return str(scenario.get("name") or "scenario")
    text = os.fspath(scenario)
    return Path(text).stem if text.endswith((".yaml", ".yml")) else text


def _unique(bag_dir: Path, name: str) -> str:
    candidate, k = name, 1
    while (bag_dir / candidate).exists():
        k += 1
        candidate = f"{name}_{k}"
    return candidate


class RunNotStarted(RuntimeError):
    """The run never started (formation-run refused its input): there is nothing to evaluate;
    the message is ``the run did not start: <formation-run's reason>``."""


@dataclass
class RunResult:
    """Outcome of :func:`formation_run`.

    ``returncode``, ``stdout`` and ``stderr`` as of :class:`subprocess.CompletedProcess`;
    ``bag`` is the recorded bag directory (None with ``record=False``, or when the run did not
    start: then ``not_started`` is formation-run's reason). The evaluation
    (:func:`formation_ctrl.evaluation.evaluate` of the bag) is computed on first use.
    """

    args: list[str]
    returncode: int
    stdout: str
    stderr: str
    bag: Path | None
    domain_id: str
    not_started: str | None = None
    _evaluation: Any = field(default=None, repr=False)

    def __repr__(self) -> str:
        if self.not_started is not None:
            return (f"RunResult(returncode={self.returncode}, the run did not start: "
                    f"{self.not_started})")
        tail = "\n".join((self.stdout + self.stderr).strip().splitlines()[-8:])
        return (f"RunResult(returncode={self.returncode}, bag={self.bag}, "
                f"domain={self.domain_id}, output tail:\n{tail})")

    @property
    def evaluation(self):
        """:class:`formation_ctrl.evaluation.Evaluation` of the bag (raises EvaluationError if
        the bag cannot be evaluated, RunNotStarted if the run did not start, ValueError
        without a bag)."""
        if self._evaluation is None:
            if self.not_started is not None:
                raise RunNotStarted(f"the run did not start: {self.not_started}")
            if self.bag is None:
                raise ValueError("the run was not recorded (record=False): nothing to evaluate")
            from formation_ctrl.evaluation import evaluate
            self._evaluation = evaluate(self.bag)
        return self._evaluation

    @property
    def report(self) -> dict[str, Any]:
        """The full JSON-able report (see :mod:`formation_ctrl.evaluation.report`)."""
        return self.evaluation.report

    def metrics(self, window: str = DEFAULT_WINDOW) -> dict[str, dict[str, Any]]:
        """Per follower: the figures of ``window`` (``all``, ``steady`` or a scenario window:
        ``max_position_error``, ``rms_position_error``, ... in m / rad) plus
        ``final_position_error`` (m), ``commands_missed`` and ``commands_late``."""
        out = {}
        for f, m in self.report["followers"].items():
            out[f] = dict(m["windows"][window], final_position_error=m["final"]["position_error"],
                          commands_missed=m["commands"]["missed"],
                          commands_late=m["commands"]["late"])
        return out

    @property
    def followers(self) -> dict[str, dict[str, Any]]:
        """:meth:`metrics` of the ``steady`` window (the last 40 % of the run)."""
        return self.metrics()

    @property
    def commands_missed(self) -> dict[str, int]:
        """Follower -> own poses the follower never answered with a command."""
        return {f: m["commands"]["missed"] for f, m in self.report["followers"].items()}

    @property
    def min_distance(self) -> float | None:
        """Smallest distance between two vehicles over the run (m; None: fewer than two)."""
        sep = self.report["formation"]["min_separation"]
        return None if sep is None else sep["distance"]

    def check(self) -> "RunResult":
        """``self`` if the run exited with 0, else AssertionError with its output."""
        if self.returncode != 0:
            raise AssertionError(f"formation-run exited with {self.returncode}:\n"
                                 f"{self.stdout}\n{self.stderr}")
        return self


def formation_run(scenario: str | os.PathLike | Mapping[str, Any], *args: str,
                  workdir: str | os.PathLike | None = None, env: dict[str, str] | None = None,
                  timeout: float = 120.0, **overrides: Any) -> RunResult:
    """Run ``formation-run SCENARIO`` over DDS on loopback in a private domain and wait for it.

    Args:
        scenario: a shipped scenario name, a scenario YAML path, or a scenario mapping (written
            to ``<workdir>/<name>.yaml``).
        args: further raw ``formation-run`` arguments (e.g. ``"--t-end", "2"``).
        workdir: directory for the bags (``<workdir>/bags``), the ROS logs
            (``<workdir>/ros_log``) and scenario files; default: a new temporary directory
            (the ROS log directory is then inherited).
        env: the child's environment (default :func:`private_env`).
        timeout: wall-clock limit of the run (s; also formation-run's ``--timeout``).
        overrides: formation-run options as keywords (:func:`option_args`): ``t_end=2.0``,
            ``mode="realtime"``, ``preset=...``, ``followers_per_process=3``,
            ``markers=False``, ``name=...``, ``bag_dir=...``, ``record=False``, ...

    Raises:
        TypeError: formation-run rejected an option (unknown keyword).
        subprocess.TimeoutExpired: the run did not end in time (it was stopped).
    """
    argv = [*args, *option_args(overrides)]
    work = Path(workdir) if workdir is not None else None

    def work_dir() -> Path:
        nonlocal work
        if work is None:
            work = Path(tempfile.mkdtemp(prefix="formation_run_"))
        work.mkdir(parents=True, exist_ok=True)
        return work

    if env is None:
        env = private_env(**({"ROS_LOG_DIR": str(work / "ros_log")} if work is not None else {}))
    if not _has(argv, "--bag-dir"):
        argv += ["--bag-dir", str(work_dir() / "bags")]
    bag_dir = Path(_value(argv, "--bag-dir"))
    name = _value(argv, "--name")
    if name is None:
        name = _unique(bag_dir, _default_name(scenario))
        argv += ["--name", name]
    if isinstance(scenario, Mapping):
        import yaml
        path = work_dir() / f"{name}.yaml"
        path.write_text(yaml.safe_dump(dict(scenario), sort_keys=False))
        scenario = path
    if not _has(argv, "--timeout"):
        argv += ["--timeout", f"{timeout:g}"]
    cmd = [str(BIN / "formation-run"), os.fspath(scenario), "--quiet", *argv]
    proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout + STOP_GRACE)
    except subprocess.TimeoutExpired:
        stop_process(proc, group=True, env=env)
        stdout, stderr = proc.communicate()
        raise subprocess.TimeoutExpired(cmd, timeout, stdout, stderr) from None
    finally:
        stop_process(proc, group=True, env=env)   # no-op unless interrupted or stragglers
    if proc.returncode == 2 and "unrecognized arguments" in stderr:
        raise TypeError(f"formation_run: {stderr.strip().splitlines()[-1]}")
    bag = bag_dir / name if not _has(argv, "--no-record") else None
    cause = None
    if proc.returncode == 2 or (bag is not None and not bag.exists()):
        bag, cause = None, _reason(stderr, proc.returncode)
    return RunResult(cmd, proc.returncode, stdout, stderr, bag, env.get("ROS_DOMAIN_ID", ""),
                     cause)


def _reason(stderr: str, code: int) -> str:
    """formation-run's one-line reason for not running (its last ``formation-run:`` line but
    the domain notice), else the last line of its output."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    own = [ln.split(":", 1)[1].strip() for ln in lines
           if ln.startswith("formation-run:") and "ROS_DOMAIN_ID=" not in ln]
    if own:
        return own[-1]
    return lines[-1] if lines else f"formation-run exited with code {code}"


def read_bag(bag: str | os.PathLike, topics: Iterable[str] | None = None) -> dict[str, list]:
    """Topic -> list of (stamp_ns or None, deserialized message) of a bag, each topic by log
    time; ``topics``: only these (the others are not deserialized; a topic not in the bag is
    left out). Read by :func:`formation_ctrl.bag.read_bag`, deserialized by the rosbags
    typestore.

    Raises:
        formation_ctrl.bag.BagError: the bag is damaged (any problem the reader met) or a
            message is not a valid one of its topic's type.
    """
    from formation_ctrl import bag as bags
    from formation_ctrl.stamps import stamp_of
    data = bags.read_bag(bag, topics)
    if data.problems:
        raise bags.BagReadError(f"{bag}: damaged: {'; '.join(data.problems)}")
    out: dict[str, list] = {}
    for _, name, _ in sorted((min(t.log_ns), name, t) for name, t in data.topics.items()
                             if t.log_ns):
        topic = data.topics[name]
        order = sorted(range(topic.count), key=topic.log_ns.__getitem__)
        messages = [topic.decode(i) for i in order]
        out[name] = [(stamp_of(m) if hasattr(m, "header") or hasattr(m, "clock") else None, m)
                     for m in messages]
    return out
