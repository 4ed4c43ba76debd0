"""What a command reads and what it writes, checked against each other before it runs.

No command writes over one of its own inputs (``check R --json R``), inside a folder it reads
(``export CAL --sofa CAL/paths.npz``), inside a calibration folder it is not writing, or where another of
its outputs goes (``export CAL --wav W --sofa W/x.sofa``: the WAV export replaces W). Paths are compared
as the file system resolves them (links, ``..``), so two spellings of one file are one file.
"""

import os
from dataclasses import dataclass
from pathlib import Path

from .errors import AncError

FILE, FOLDER, REPLACED = "file", "folder", "replaced"  # an output: a file, a folder made, a folder replaced


@dataclass(frozen=True)
class Input:
    what: str  # 'the rig file', 'the calibration folder' ...
    path: Path
    folder: bool = False


@dataclass(frozen=True)
class Output:
    option: str  # '--json', '--sofa' ...
    path: Path
    kind: str = FILE


def _real(path):
    return Path(os.path.realpath(path))


def _within(path, folder):
    """True when `path` is `folder` or lies under it (both resolved)."""
    return path == folder or folder in path.parents


def calibration_folder_of(path):
    """The calibration folder of anc-audio's that `path` lies in (resolved), or None."""
    from .calibration.store import is_ours

    for parent in _real(path).parents:
        if parent.is_dir() and is_ours(parent):
            return parent
    return None


def check(inputs, outputs, writes=()):
    """Refuse, in one line naming the option and the path, an output that would overwrite or remove an input
    or another output, or that lies inside a calibration folder not in `writes` (the calibration folders
    the command writes itself), or that is one of a calibration's own files."""
    from .calibration.store import OUR_FILES

    writes = {_real(w) for w in writes}
    for n, out in enumerate(outputs):
        o = _real(out.path)
        for src in inputs:
            s = _real(src.path)
            if not src.folder and o == s:
                raise AncError(f"{out.option} {out.path}: is {src.what}, which this command reads: give another name")
            if src.folder and _within(o, s) and s not in writes:
                raise AncError(f"{out.option} {out.path}: lies inside {src.what} {src.path}, which this command "
                               "reads: write it elsewhere")
            if out.kind == REPLACED and _within(s, o):
                raise AncError(f"{out.option} {out.path}: holds {src.what} {src.path}, and the folder is replaced: "
                               "give another folder")
        for other in outputs[n + 1:]:
            p = _real(other.path)
            if p == o:
                raise AncError(f"{out.option} {out.path} and {other.option} {other.path}: the same path: give each "
                               "its own")
            for a, b, pa in ((out, other, p), (other, out, o)):
                if a.kind == REPLACED and _within(pa, _real(a.path)):
                    raise AncError(f"{b.option} {b.path}: lies inside the {a.option} folder {a.path}, which the "
                                   "command replaces: write it elsewhere")
        cal = calibration_folder_of(o) if out.kind == FILE else None
        if out.kind != FILE and o.is_dir():
            from .calibration.store import is_ours

            cal = o if is_ours(o) else calibration_folder_of(o)
        if cal is None:
            continue
        if cal not in writes:
            raise AncError(f"{out.option} {out.path}: lies inside the calibration folder {cal}, which this command "
                           "does not write: a calibration folder holds what anc-audio measured; write it elsewhere")
        if o.parent == cal and o.name in OUR_FILES:
            raise AncError(f"{out.option} {out.path}: is a file of the calibration in {cal}: give another name")


def check_command(args, resolve_rig):
    """:func:`check` for a parsed command line: its inputs (the rig files, the events file, the calibration
    folders, the --from measurements) against its outputs (--json, the --sofa pair, --wav, a run's or study's
    --out), the calibration folder that calibrate and identify write being theirs to write. `resolve_rig`
    turns a rig argument into its file (a rig that does not resolve is left to the command to refuse)."""
    rigs = getattr(args, "rig", None)
    rigs = [rigs] if isinstance(rigs, str) else list(rigs or [])
    if getattr(args, "simulator", None) and not getattr(args, "no_simulator", False):
        rigs.append(args.simulator)
    inputs, files = [], []
    for name in rigs:
        try:
            path = resolve_rig(name)
        except AncError:
            continue
        inputs.append(Input("the rig file", path))
        files.append(path)
    if getattr(args, "events", None):
        inputs.append(Input("the --events file", Path(args.events)))
    for folder in (getattr(args, "calibration", None), getattr(args, "folder", None)):
        if folder:
            inputs.append(Input("the calibration folder", Path(folder), folder=True))
    source = getattr(args, "source", None)
    if source:
        inputs.append(Input("the --from measurements", Path(source), folder=Path(source).is_dir()))
    outputs = [Output("--json", Path(args.json))] if getattr(args, "json", None) else []
    if getattr(args, "figure", None):
        outputs.append(Output("--figure", Path(args.figure)))
    if getattr(args, "sofa", None):
        sofa = Path(args.sofa)
        outputs += [Output("--sofa", sofa), Output("--sofa", sofa.with_name(sofa.stem + "-ir" + (sofa.suffix or
                                                                                              ".sofa")))]
    if getattr(args, "wav", None):
        outputs.append(Output("--wav", Path(args.wav), REPLACED))
    writes = []
    if args.command in ("calibrate", "identify"):  # the calibration folder the command writes
        writes = [Path(args.out)] if args.out else [Path(args.folder)] if getattr(args, "folder", None) else []
        if not writes and files:
            writes = [Path("calibrate") / _rig_name(files[0])]
    elif getattr(args, "out", None):  # run, demo, study: a folder of results made inside --out
        outputs.append(Output("--out", Path(args.out), FOLDER))
    check(inputs, outputs, writes)


def _rig_name(path):
    """The name of the rig in file `path` (its file name where it cannot be read: the command says why)."""
    from . import rig

    try:
        return rig.load(path).name
    except AncError:
        return Path(path).stem
