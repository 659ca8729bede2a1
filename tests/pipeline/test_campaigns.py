"""Every device campaign (experiments/device/campaigns/*.txt) plans: its run_all arguments and --set items
are valid, and so are its @check / @gate lines' for a script with ``parse_args`` (bench_breakdown, bench_env, check_event_interp), so no GPU call is
spent on a typo.  A dry run writes nothing.  The lines are split as run.sh splits
them (bash word splitting of an unquoted variable, no globbing: whitespace only, quotes stay literal)."""
import glob
import io
import os

import pytest

from eventvla_jax.pipeline import main_job
from eventvla_jax.pipeline.paths import ROOT
from tests._scripts import load_script

CAMPAIGNS = sorted(glob.glob(os.path.join(ROOT, "experiments", "device", "campaigns", "*.txt")))


def _lines(path):
    for raw in open(path):
        line = raw.strip()
        if line and not line.startswith("#"):
            variant, _, args = line.partition(" ")
            assert "'" not in args, f"{path}: {variant}: run.sh passes quotes through literally; write lists unquoted"
            yield variant, args.split()


def test_there_are_campaigns():
    assert {"probe", "shift", "shift2", "shift2w", "wristev", "bench22"} <= {os.path.basename(p)[:-4] for p in CAMPAIGNS}


@pytest.mark.parametrize("path", CAMPAIGNS, ids=lambda p: os.path.basename(p))
def test_campaign_lines_plan(path, tmp_path):
    variants, checks, parsers = [], 0, {}
    for variant, args in _lines(path):
        if variant == "@seed":  # another campaign's committed seed (run.sh imports it on a fresh machine)
            assert len(args) == 1 and os.path.exists(os.path.join(ROOT, "experiments", "device", "seeds",
                                                                  args[0] + ".manifest.json")), (path, args)
            continue
        if variant in ("@check", "@gate"):  # a gate is a check whose failure stops the campaign
            assert args and os.path.exists(os.path.join(ROOT, args[0])), f"{path}: check script {args[:1]} missing"
            assert "--json" not in args  # run.sh adds it
            script = os.path.basename(args[0])[:-3]
            if args[0].startswith("experiments/") and script not in parsers:
                parsers[script] = getattr(load_script(script), "parse_args", None)
            if parsers.get(script) is not None:  # a script that validates its arguments before compiling
                parsers[script](args[1:] + ["--json", str(tmp_path / "check.json")])
            checks += 1
            continue
        variants.append(variant)
        out = tmp_path / variant
        res = main_job.main(["--out", str(out), *args, "--dry-run"], out=io.StringIO())
        assert res["plan"] and not out.exists(), (path, variant)
    assert variants or checks, f"{path}: no run and no check"  # a campaign of checks only (bench22) is fine
    assert len(set(variants)) == len(variants), f"{path}: variant names must be unique"
