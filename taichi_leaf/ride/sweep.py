"""Sweeps of independent cases through Dask distributed: study cells x road seeds, friction samples, ...

A ``Sweep`` is a list of ``Case`` (a key and the case function's parameters), optionally each starting
from a shared setup (e.g. a friction's preload and static load, done once for all its roads: a Dask task
the cases depend on). ``run`` sends the same task graph to a ``LocalCluster`` (one process per worker,
one thread each; default: a worker per core) or, with ``scheduler``, to an existing cluster: one code
path for one machine and many. Each worker process initialises Taichi itself on the sweep's arch with one
CPU thread (a case's result does not depend on the worker that ran it, nor on how many there are).

The folder of a sweep: ``sweep.json`` (its definition and the definition's hash), ``results/<key>.json``
(each finished case's row, written atomically as it finishes, by the client: a cluster's workers need no
shared disk for them), ``cases/<key>/`` (files a case writes itself, on the worker's disk: on a cluster
the out folder must be a shared path to have them), ``sweep.csv`` (every row, in case order, gathered from those files). ``resume``
runs only the cases without a result file, and only for the definition that wrote ``sweep.json``.
A progress bar (tqdm) counts the cases' ``cost`` (e.g. simulated road seconds); a case function reports
its own progress through the callable it is given (Dask worker events).
"""

import csv
import hashlib
import json
import math
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from ..files import write_atomic

CONNECT_S = 10          # s to reach a scheduler before --scheduler is declared unreachable
DEFINITION = "sweep.json"
RESULTS = "results"
CASES = "cases"
TABLE = "sweep.csv"
_TOPIC = "taichi-leaf-sweep-progress"


@dataclass(frozen=True)
class Case:
    """One independent case: ``key`` (unique; results/<key>.json), ``params`` (JSON-able, the case function's
    first argument), ``setup`` (key of the shared setup it starts from, or None), ``cost`` (progress units)."""

    key: str
    params: dict
    setup: Optional[str] = None
    cost: float = 1.0


@dataclass(frozen=True)
class Sweep:
    """``case_fn(params, setup_value, progress, folder) -> row`` (a JSON-able dict; progress(amount) reports part
    of the case's cost done; folder: out/cases/<key>, for the case's own files) for every case; ``setup_fn(params) -> value`` for every ``setups`` key (name -> params)
    a case needs. ``definition``: everything else the rows depend on (JSON-able); with the cases and setups it
    makes the hash that ``resume`` checks. ``arch``: the Taichi backend of the workers (None: no Taichi)."""

    name: str
    case_fn: Callable
    cases: tuple
    definition: dict
    setup_fn: Optional[Callable] = None
    setups: dict = field(default_factory=dict)
    arch: Optional[str] = "cpu"
    unit: str = "case"

    def __post_init__(self):
        keys = [c.key for c in self.cases]
        if len(set(keys)) != len(keys):
            raise ValueError(f"sweep {self.name!r}: case keys repeat")
        missing = sorted({c.setup for c in self.cases if c.setup is not None} - set(self.setups))
        if missing:
            raise ValueError(f"sweep {self.name!r}: cases name setups {missing} it does not define")

    def content(self):
        """The JSON-able definition that sweep.json holds (hashed)."""
        return dict(name=self.name, definition=self.definition, setups=self.setups,
                    cases={c.key: dict(params=c.params, setup=c.setup) for c in self.cases})


def digest(content):
    """SHA-256 (16 hex digits) of a JSON-able value, keys sorted."""
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


def _differences(old, new):
    """What differs between two sweep.json contents, in words (definition keys, setups, cases)."""
    out = [f"definition.{k}: {old['definition'].get(k)!r} there, {new['definition'].get(k)!r} now"
           for k in sorted(set(old["definition"]) | set(new["definition"]))
           if old["definition"].get(k) != new["definition"].get(k)]
    if old.get("name") != new["name"]:
        out.insert(0, f"sweep {old.get('name')!r} there, {new['name']!r} now")
    for what in ("cases", "setups"):
        a, b = old.get(what, {}), new[what]
        gone, added = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
        for words, keys in (("only there", gone), ("only now", added), ("changed", changed)):
            if keys:
                out.append(f"{what} {words}: {', '.join(keys[:4])}" + (f" (+{len(keys) - 4})" if len(keys) > 4 else ""))
    return out


def prepare(sweep, out, resume=False):
    """Write (or, with ``resume``, check) ``out/sweep.json``; returns the keys of the cases already done.
    A resume folder of another definition is refused, naming what differs."""
    out = Path(out)
    content = sweep.content()
    path = out / DEFINITION
    if resume:
        if not path.is_file():
            raise ValueError(f"{path}: no sweep definition to resume (not a sweep folder, or the sweep was never "
                             f"started there): run without --resume")
        try:
            old = json.loads(path.read_text())
            old_hash = old["hash"]
        except (ValueError, KeyError) as e:
            raise ValueError(f"{path}: not a sweep definition ({e})") from None
        if old_hash != digest(content):
            diff = _differences(old.get("content", {}), content) if "content" in old else []
            raise ValueError(f"{path}: --resume refused, written by another sweep definition (hash {old_hash}, now "
                             f"{digest(content)}): " + ("; ".join(diff) or "content differs"))
        folder = out / RESULTS
        return {c.key for c in sweep.cases if (folder / f"{c.key}.json").is_file()}
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULTS).mkdir(exist_ok=True)
    write_atomic(path, json.dumps(dict(hash=digest(content), content=content), indent=1, sort_keys=True) + "\n")
    return set()


@contextmanager
def client(scheduler=None, workers=None):
    """A Dask client: of the cluster at ``scheduler`` (an address, e.g. tcp://host:8786), else of a new
    LocalCluster with ``workers`` processes (default: one per core), one thread each, no dashboard. An
    address that does not answer within CONNECT_S raises ValueError naming --scheduler."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None:
            raise ValueError(f"--jobs {workers} and --scheduler {scheduler}: the cluster has its own workers; "
                             f"give one of them")
        try:
            c = Client(scheduler, timeout=CONNECT_S)
        except (OSError, ValueError, TypeError) as e:
            raise ValueError(f"--scheduler {scheduler}: no Dask scheduler answers there ({e})") from None
        try:
            yield c
        finally:
            c.close()
        return
    n = os.cpu_count() if workers is None else workers
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"--jobs {workers!r}: the number of local worker processes must be an integer >= 1")
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as c:
        yield c


def _on_worker(fn, arch, *args):
    """A task: Taichi on ``arch`` with one CPU thread in this worker process (a no-op after the first task),
    then fn(*args)."""
    if arch is not None:
        import taichi_leaf
        taichi_leaf.init(arch=arch, threads=1)
    return fn(*args)


def _progress(key):
    """progress(amount) of a case on a worker: a Dask event the client's bar picks up."""
    from dask.distributed import get_worker

    worker = get_worker()
    return lambda amount: worker.log_event(_TOPIC, [key, float(amount)])


def _case_task(case_fn, arch, key, params, setup, folder):
    return _on_worker(case_fn, arch, params, setup, _progress(key), folder)


def run(sweep, out, scheduler=None, workers=None, resume=False, progress=True, on_result=None, dask_client=None):
    """Run the cases of ``sweep`` that ``out`` has no result of (all of them unless ``resume``) on a Dask
    cluster (``client``; or ``dask_client``, an open one), writing each row to out/results/<key>.json as it
    finishes; then gather every row into out/sweep.csv. on_result(row, n_written) is called after each write.
    A case's error or a stop (KeyboardInterrupt) cancels the rest; the rows written stay. Returns the rows in
    case order."""
    out = Path(out)
    done = prepare(sweep, out, resume)
    todo = [c for c in sweep.cases if c.key not in done]
    if todo:
        if dask_client is not None:
            _submit(sweep, todo, out, dask_client, progress, on_result)
        else:
            with client(scheduler, workers) as c:
                _submit(sweep, todo, out, c, progress, on_result)
    rows = [json.loads((out / RESULTS / f"{c.key}.json").read_text()) for c in sweep.cases]
    write_table(out / TABLE, rows)
    return rows


def _submit(sweep, todo, out, c, progress, on_result):
    from dask.distributed import as_completed
    from tqdm import tqdm

    tag = digest([sweep.content(), str(out.resolve())])     # task keys: one sweep in one folder
    setups = {k: c.submit(_on_worker, sweep.setup_fn, sweep.arch, sweep.setups[k], key=f"setup-{tag}-{k}")
              for k in dict.fromkeys(case.setup for case in todo if case.setup is not None)}
    futures = {c.submit(_case_task, sweep.case_fn, sweep.arch, case.key, case.params,
                        setups[case.setup] if case.setup is not None else None, str((out / CASES / case.key).resolve()),
                        key=f"case-{tag}-{case.key}"): case
               for case in todo}
    reported, lock = {case.key: 0.0 for case in todo}, threading.Lock()
    with tqdm(total=sum(case.cost for case in todo), unit=sweep.unit, desc=f"{sweep.name} ({len(todo)} cases)",
              disable=not progress, dynamic_ncols=True, mininterval=1.0,
              bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} {unit} [{elapsed}<{remaining}{postfix}]") as bar:
        cases = {case.key: case for case in todo}

        def advance(key, amount):
            with lock:
                if key not in reported:          # an event after its case's end
                    return
                amount = min(amount, cases[key].cost - reported[key])
                reported[key] += amount
                bar.update(min(amount, bar.total - bar.n))   # (the costs' sums differ by round-off: no overshoot)

        def event(ev):
            key, amount = ev[1]
            advance(key, amount)

        if progress:
            c.subscribe_topic(_TOPIC, event)
        written = 0
        try:
            for fut in as_completed(futures):
                case = futures[fut]
                row = fut.result()                 # re-raises a case's error here
                write_atomic(out / RESULTS / f"{case.key}.json", json.dumps(row) + "\n")
                written += 1
                advance(case.key, math.inf)
                with lock:
                    reported.pop(case.key)
                bar.set_postfix_str(case.key, refresh=False)
                if on_result is not None:
                    on_result(row, written)
        finally:
            if progress:
                c.unsubscribe_topic(_TOPIC)
            c.cancel([f for f in futures if not f.done()] + list(setups.values()), force=True)


def write_table(path, rows):
    """CSV of the rows (the union of their keys, in first-seen order); lists as space-separated values."""
    names = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, names)
        w.writeheader()
        for r in rows:
            w.writerow({k: " ".join(map(repr, v)) if isinstance(v, list) else repr(v) if isinstance(v, float) else v
                        for k, v in r.items()})
