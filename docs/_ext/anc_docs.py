"""Sphinx extension of anc-audio's documentation: what the pages say is read from the code, or checked against it.

- ``<!-- rig-reference -->`` in a page becomes the rig file's reference tables, made by
  :func:`anc_audio.rig_reference.markdown` from the reader itself.
- Every ``anc-audio ...`` a page shows (an inline code span, or a line of a ``sh`` / ``console`` block) is
  checked against the command line's parser: a concrete command (no placeholders) must parse as it stands,
  and name a bundled rig that exists; a synopsis (``RIG``, ``[--json FILE]``) must name a command and only
  options that command has. A page that shows what the code does not do fails the build (``-W``).
"""

import contextlib
import io
import re
import shlex

MARKER = "<!-- rig-reference -->"
INLINE = re.compile(r"(?<!`)`(anc-audio [^`]+)`(?!`)")
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.M | re.S)
PLACEHOLDER = re.compile(r"\[|\]|\.\.\.|\||\b[A-Z][A-Z_]+\b")


def commands(text):
    """Every anc-audio command a Markdown page shows: ``(line, command)`` pairs."""
    found = []
    for m in FENCE.finditer(text):
        if m.group(1) in ("sh", "console", "bash", "shell"):
            first = text.count("\n", 0, m.start(2)) + 1
            for i, line in enumerate(m.group(2).splitlines()):
                line = line.split("#", 1)[0] if not line.lstrip().startswith("#") else ""
                for part in re.split(r"&&|;|\|", line):
                    part = part.strip().removeprefix("$ ").strip()
                    part = re.sub(r"^(\S*/)?\.?venv/bin/", "", part)
                    if part.startswith("anc-audio ") or part == "anc-audio":
                        found.append((first + i, part))
    outside = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    for m in INLINE.finditer(outside):
        found.append((outside.count("\n", 0, m.start()) + 1, m.group(1)))
    return found


def problem(command):
    """What is wrong with one shown command (None if nothing): checked against the real parser."""
    from anc_audio import bundled
    from anc_audio.cli import build_parser

    parser = build_parser()
    try:
        words = shlex.split(command)[1:]
    except ValueError as exc:
        return f"{command!r}: not a command line ({exc})"
    if not words or words[0].startswith("-"):
        return _parses(parser, words, command)
    sub, name, rest = parser, [], list(words)
    while rest and _choices(sub) is not None and not rest[0].startswith("-"):  # `rig new`: down each level
        if PLACEHOLDER.fullmatch(rest[0]):
            return None  # `anc-audio COMMAND --help`: a synopsis of every command
        if rest[0] not in _choices(sub):
            return (f"{command!r}: anc-audio {' '.join(name) + ' ' if name else ''}has no command {rest[0]!r} "
                    f"(it has: {', '.join(_choices(sub))})")
        name.append(rest.pop(0))
        sub = _choices(sub)[name[-1]]
    name = " ".join(name)
    options = sub._option_string_actions
    for opt in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", command):
        if opt not in options:
            return f"{command!r}: {name} has no option {opt}"
    if PLACEHOLDER.search(command):
        return None  # a synopsis: its command and options exist
    message = _parses(parser, words, command)
    if message and "the following arguments are required" in message:
        return None  # the command named in the text, not a whole command line: its options exist
    if message:
        return message
    args = parser.parse_args(words)
    names = sorted(p.stem for p in bundled.rigs_dir().glob("*.yaml"))
    for key in ("rig", "rigs"):
        rig = getattr(args, key, None)
        for r in rig if isinstance(rig, list) else [rig]:
            if isinstance(r, str) and "/" not in r and not r.endswith((".yaml", ".yml")) and r not in names:
                return f"{command!r}: no bundled rig {r!r} (bundled: {', '.join(names)})"
    return None


def _choices(parser):
    """A parser's subcommands (name -> parser), or None."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return None


def _parses(parser, words, command):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(words)
    except SystemExit as exc:
        if exc.code:
            return f"{command!r}: does not parse: {err.getvalue().strip()}"
    return None


def _source_read(app, docname, source):
    text = source[0]
    if MARKER in text:
        from anc_audio.rig_reference import markdown

        text = text.replace(MARKER, markdown())
    for line, command in commands(text):
        message = problem(command)
        if message:
            from sphinx.util import logging

            logging.getLogger(__name__).warning(message, location=(docname, line))
    source[0] = text


def setup(app):
    app.connect("source-read", _source_read)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
