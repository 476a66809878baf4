"""Every ``--option`` that the project's messages name (errors, hints, help texts) is an option of a command."""

import io
import re
import tokenize
from pathlib import Path

import typer

import nvsaug
from nvsaug.cli import app

OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:-[a-z0-9]+)*")
#: modules that build other programs' command lines (headless Chromium's flags)
FOREIGN_MODULES = {"qa/browser.py"}


def all_options() -> set[str]:
    group = typer.main.get_command(app)
    out = {"--help"}
    for cmd in (group, *group.commands.values()):  # the group's own options (--debug, ...) too
        for p in cmd.params:
            out.update(o for o in (*p.opts, *getattr(p, "secondary_opts", ())) if o.startswith("--"))
    return out


def named_in_strings() -> dict[str, list[str]]:
    """``{option: ["file:line", …]}`` of every --option in a string literal of the package."""
    found: dict[str, list[str]] = {}
    root = Path(nvsaug.__file__).parent
    for path in sorted(root.rglob("*.py")):
        if str(path.relative_to(root)) in FOREIGN_MODULES:
            continue
        toks = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
        for tok in toks:
            if tok.type != tokenize.STRING:
                continue
            for opt in OPTION.findall(tok.string):
                found.setdefault(opt, []).append(f"{path.relative_to(root)}:{tok.start[0]}")
    return found


def test_every_option_a_message_names_exists():
    known = all_options()
    named = named_in_strings()
    assert len(named) > 40  # the scan sees the messages
    missing = {o: where for o, where in named.items() if o not in known}
    assert not missing, f"options named in messages that no command has: {missing}"


def test_no_align_orientations_is_a_recon_option():
    group = typer.main.get_command(app)
    opts = {o for p in group.commands["recon"].params for o in (*p.opts, *getattr(p, "secondary_opts", ()))}
    assert "--no-align-orientations" in opts and "--intrinsics-tolerance" in opts
