"""Runs' way back from the device for benchmarks/experiments.py: `pack` them into a tar there,
`import_runs` them into the repository here (thinned and gzipped; the parts of a β-sensitivity
sweep, `SENSITIVITY_PARTS`, into their whole sweep; the two `SEED_HALVES` of a run into that
run).
"""

import gzip
import json
import tarfile
from pathlib import Path

from experiments_table import SEED_HALVES, SENSITIVITY, SENSITIVITY_BETAS, SENSITIVITY_PARTS

from amf_jax.config import HOST_KEYS  # config and variants import without JAX
from amf_jax.variants import SWEEP_FILE


def pack(out: Path, tar_path: Path) -> None:
    """The run directories under `out`, checkpoints left out, in one tar.gz."""

    def keep(info: tarfile.TarInfo):
        return None if "/checkpoints" in info.name or info.name.endswith("checkpoints") else info

    with tarfile.open(tar_path, "w:gz") as tar:
        tar.add(out, arcname=out.name, filter=keep)


IMPORTED = ("config.yaml", "wall.json", "run_info.json", "metrics.jsonl")
METRICS_GZ = "metrics.jsonl.gz"  # amf_jax.plot.METRICS_GZ (not imported: jax takes seconds)


def _thin(text: str, every: int) -> str:
    """metrics.jsonl with each seed's rows thinned to every `every`-th iteration, its first and
    last rows always kept."""
    rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    first, last = {}, {}
    for i, row in enumerate(rows):
        first.setdefault(row.get("seed", 0), i)
        last[row.get("seed", 0)] = i
    ends = {*first.values(), *last.values()}
    rows = [r for i, r in enumerate(rows) if i in ends or r["iteration"] % every == 0]
    return "".join(json.dumps(r) + "\n" for r in rows)


def _dir_files(run_dir: Path):
    """(file name, text) of the files to import from one run directory: those of IMPORTED,
    and an imported run's `metrics.jsonl.gz` as its metrics.jsonl where there is no plain one
    (`_thin` keeps every row it kept before, so importing an imported run changes nothing)."""
    for name in IMPORTED:
        path = run_dir / name
        if path.is_file():
            yield name, path.read_text()
        elif name == "metrics.jsonl" and (run_dir / METRICS_GZ).is_file():
            yield name, gzip.decompress((run_dir / METRICS_GZ).read_bytes()).decode()


def _sweep_ended(sweep_dir: Path) -> bool:
    """Whether a sweep's directory is one to import: it has ended (its wall.json, written when
    its program stops), or it was imported before (a sweep.json and gzipped variant metrics;
    one imported from its parts has no wall.json of its own, only its variants do)."""
    if (sweep_dir / "wall.json").exists():
        return True
    return (sweep_dir / SWEEP_FILE).exists() and any(sweep_dir.glob(f"*/{METRICS_GZ}"))


def _run_files(source: Path):
    """(run name, file name, text) of the files to import: from a tar made by `pack`
    (`parent/run/file`), or from a directory of run directories (`source/run/file`), there
    only runs that have ended (with a `wall.json`), not those still going, and the sweeps
    `_sweep_ended` lets through; a run directory itself (one that holds a `wall.json` and a
    `metrics.jsonl` or, imported before, a `metrics.jsonl.gz`) is imported as that run."""
    has_metrics = any((source / name).exists() for name in ("metrics.jsonl", METRICS_GZ))
    if source.is_dir() and (source / "wall.json").exists() and has_metrics:
        for name, text in _dir_files(source):
            yield source.name, name, text
        return
    if source.is_dir():
        for run_dir in sorted(p.parent for p in source.glob("*/wall.json")):
            for name, text in _dir_files(run_dir):
                yield run_dir.name, name, text
        # A sweep's variants, `source/sweep/<i>/file`, once the sweep has ended.
        for variant in sorted(p for p in source.glob("*/*") if p.is_dir()):
            if _sweep_ended(variant.parent):
                for name, text in _dir_files(variant):
                    yield f"{variant.parent.name}/{variant.name}", name, text
        for path in sorted(source.glob(f"*/{SWEEP_FILE}")):
            if _sweep_ended(path.parent):
                yield path.parent.name, path.name, path.read_text()
        return
    with tarfile.open(source) as tar:
        for member in tar.getmembers():
            parts = Path(member.name).parts
            name = parts[-1] if member.isfile() else ""
            if len(parts) == 3 and (name in IMPORTED or name == SWEEP_FILE):
                yield parts[1], name, tar.extractfile(member).read().decode()
            elif len(parts) == 4 and name in IMPORTED:  # a sweep's variant
                yield f"{parts[1]}/{parts[2]}", name, tar.extractfile(member).read().decode()


def _part_sweep_record(name: str) -> dict:
    """The sweep.json of SENSITIVITY sweep `name` before any of its parts is imported: its
    three β as variants 0-2 of one program, each "not run"."""
    return {
        "argv": [o for o in SENSITIVITY[name] if o != "-m"],
        "swept": ["env.beta"],
        "programs": [{"keys": {}, "variants": list(range(len(SENSITIVITY_BETAS)))}],
        "variants": [
            {
                "index": i,
                "dir": str(i),
                "program": 0,
                "overrides": {"env.beta": f"{beta:g}"},
                "values": {"env.beta": beta},
                "status": "not run",
            }
            for i, beta in enumerate(SENSITIVITY_BETAS)
        ],
        "parts": {},
    }


_VARIANT_KEYS = ("index", "dir", "program", "overrides", "values")  # a variant's place and β


def _merge_part(record: dict, part: str, text: str) -> None:
    """Put part `part`'s one variant into `record` (the whole sweep's sweep.json, in place) at
    its β's place (its status and the other keys a run writes; the place and β from the whole
    sweep's template: a one-β program has no swept axis, so its own record names no β).
    ValueError for a part that is not the one-β program its name says, or a `record` of a whole
    sweep."""
    sweep, i = SENSITIVITY_PARTS[part]
    got = json.loads(text)
    betas = [a.partition("=")[2] for a in got.get("argv", []) if a.startswith("env.beta=")]
    if len(got.get("variants", [])) != 1 or betas[-1:] != [f"{SENSITIVITY_BETAS[i]:g}"]:
        raise ValueError(f"{part}: not the one-β sweep env.beta={SENSITIVITY_BETAS[i]:g}")
    if "parts" not in record:
        raise ValueError(f"{sweep} was imported as one whole sweep; import its parts elsewhere")
    template = _part_sweep_record(sweep)["variants"][i]
    record["variants"][i] = {**got["variants"][0], **{k: template[k] for k in _VARIANT_KEYS}}
    parts = {**record["parts"], str(i): {"name": part, "argv": got["argv"]}}
    record["parts"] = dict(sorted(parts.items(), key=lambda item: int(item[0])))


def _route_parts(files: list, dest: Path) -> list:
    """The files to import with those of SENSITIVITY_PARTS runs moved into their whole sweep:
    a part's variant files into `<sweep>/<i>/`, its wall.json beside them, its sweep.json
    merged into `<sweep>/sweep.json` (the one in `dest`, else a fresh `_part_sweep_record`).
    Every check comes first (ValueError: a malformed part, parts and a whole sweep of one
    name), so nothing is written for a bad import."""
    records: dict[str, dict] = {}

    def record(sweep: str) -> dict:
        if sweep not in records:
            path = dest / sweep / SWEEP_FILE
            records[sweep] = (
                json.loads(path.read_text()) if path.exists() else _part_sweep_record(sweep)
            )
        return records[sweep]

    whole = {run: text for run, name, text in files if name == SWEEP_FILE and run in SENSITIVITY}
    for run, name, text in files:
        if name == SWEEP_FILE and run in SENSITIVITY_PARTS:
            sweep = SENSITIVITY_PARTS[run][0]
            if sweep in whole:
                raise ValueError(f"{sweep} and its part {run} in one import; import one of them")
            _merge_part(record(sweep), run, text)
    parted = {run.partition("/")[0] for run, _, _ in files} & set(SENSITIVITY_PARTS)
    if missing := sorted(parted - {run for run, name, _ in files if name == SWEEP_FILE}):
        raise ValueError(f"{missing[0]}: a part without its {SWEEP_FILE}")
    for sweep, text in whole.items():  # a whole sweep over one made of parts (not itself)
        path = dest / sweep / SWEEP_FILE
        if path.exists() and "parts" in json.loads(path.read_text()) and path.read_text() != text:
            raise ValueError(f"{sweep} in {dest} was made of parts; import the whole one elsewhere")
    routed = []
    for run, name, text in files:
        top = run.partition("/")[0]
        if top not in SENSITIVITY_PARTS:
            routed.append((run, name, text))
        elif name != SWEEP_FILE:  # `part/0/file`, or the part's own wall.json
            sweep, i = SENSITIVITY_PARTS[top]
            routed.append((f"{sweep}/{i}", name, text))
    routed += [
        (sweep, SWEEP_FILE, json.dumps(rec, indent=1) + "\n") for sweep, rec in records.items()
    ]
    return routed


def _join_halves(files: list) -> list:
    """The files to import with each pair of SEED_HALVES runs joined into their whole run:
    both halves' metrics rows (each row names its seed), the config of ten seeds from the
    first seed on, run_info's starts of both, and a wall.json of the two halves side by side
    (wall time the longer one's, `halves` both records). ValueError where a half comes without
    its other half or the two differ in more than their seeds and host-loop keys (`HOST_KEYS`:
    checkpoint_every and the like; the first half's are kept)."""
    import yaml  # here only: a dependency of the trainer's config, not of this script

    by_whole: dict[str, dict[int, dict[str, str]]] = {}
    kept = []
    for run, name, text in files:
        if run in SEED_HALVES:
            whole, lo = SEED_HALVES[run]
            by_whole.setdefault(whole, {}).setdefault(lo, {})[name] = text
        else:
            kept.append((run, name, text))
    for whole, halves in sorted(by_whole.items()):
        parts = [p for p, (w, _) in SEED_HALVES.items() if w == whole]
        if len(halves) != len(parts):
            raise ValueError(f"{whole}: both halves ({', '.join(parts)}) go in one import")
        (lo, a), (_, b) = sorted(halves.items())
        for need in ("config.yaml", "wall.json", "metrics.jsonl"):
            if need not in a or need not in b:
                raise ValueError(f"{whole}: a half without its {need}")

        ca, cb = yaml.safe_load(a["config.yaml"]), yaml.safe_load(b["config.yaml"])
        differ = sorted(
            k for k in {*ca, *cb} - {"seed", "num_seeds", *HOST_KEYS} if ca.get(k) != cb.get(k)
        )
        if differ or cb["seed"] != ca["seed"] + ca["num_seeds"]:
            raise ValueError(f"{whole}: the halves differ in {differ or ['seed']}")
        config = {**ca, "num_seeds": ca["num_seeds"] + cb["num_seeds"]}
        config["run_dir"] = str(Path(str(ca.get("run_dir", whole))).parent / whole)
        wa, wb = json.loads(a["wall.json"]), json.loads(b["wall.json"])
        devices = sorted({str(w.get("device", "?")) for w in (wa, wb)})
        wall = {
            "name": whole,
            "device": " / ".join(devices),
            "finished": bool(wa.get("finished")) and bool(wb.get("finished")),
            "parallel": max(wa.get("parallel", 1), wb.get("parallel", 1)),
            "halves": [wa, wb],
        }
        if "wall_s" in wa and "wall_s" in wb:
            wall["wall_s"] = max(wa["wall_s"], wb["wall_s"])
        if wa.get("wall_s_complete") is False or wb.get("wall_s_complete") is False:
            wall["wall_s_complete"] = False
        joined = {
            "config.yaml": yaml.safe_dump(config, sort_keys=False),
            "wall.json": json.dumps(wall, indent=2) + "\n",
            "metrics.jsonl": a["metrics.jsonl"].rstrip("\n") + "\n" + b["metrics.jsonl"],
        }
        if "run_info.json" in a and "run_info.json" in b:
            starts = [json.loads(h["run_info.json"]).get("starts", []) for h in (a, b)]
            joined["run_info.json"] = json.dumps({"starts": starts[0] + starts[1]}, indent=1) + "\n"
        kept += [(whole, name, text) for name, text in joined.items()]
    return kept


def import_runs(source: Path, dest: Path, every: int) -> list[Path]:
    """Copy runs into `dest` from a tar of `pack` or a directory of run directories (a run
    made on this machine): config.yaml, wall.json, run_info.json, and metrics.jsonl thinned
    by `_thin` and stored gzipped as metrics.jsonl.gz (no timestamp in the header, so the same
    rows give the same bytes); checkpoints, TensorBoard events and logs stay out of the
    repository. A part of a β-sensitivity sweep (SENSITIVITY_PARTS) goes into its whole sweep
    (`_route_parts`; ValueError, nothing written, for a bad one), the two SEED_HALVES of a run
    into that run (`_join_halves`, likewise)."""
    done = []
    for run, name, text in _route_parts(_join_halves(list(_run_files(source))), dest):
        run_dir = dest / run
        run_dir.mkdir(parents=True, exist_ok=True)
        if name == "metrics.jsonl":
            data = _thin(text, every).encode()
            (run_dir / METRICS_GZ).write_bytes(gzip.compress(data, compresslevel=9, mtime=0))
            (run_dir / name).unlink(missing_ok=True)  # an earlier, uncompressed import
            done.append(run_dir)
            continue
        (run_dir / name).write_text(text)
    return done
