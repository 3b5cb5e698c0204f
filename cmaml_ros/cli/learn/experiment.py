"""`cmaml-ros experiment`: studies as data: run, report, export, save and restore a study.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

import json
from pathlib import Path

from cmaml_ros.cli.common import (
    CliError,
)


def cmd_experiment(args) -> int:
    from cmaml_ros.studies.progress import pack_path, restore_progress, save_progress
    from cmaml_ros.studies.report import study_report
    from cmaml_ros.studies.run import export_study, reexec_with_env, run_study, study_status
    from cmaml_ros.studies.study import env_mismatch, load_study, restrict_study, study_dict

    for name, actions in _EXPERIMENT_OPTIONS.items():
        if getattr(args, name) not in (None, False) and args.action not in actions:
            flag = "--" + name.replace("_", "-")
            names = ", ".join(actions[:-1]) + " and " * (len(actions) > 1) + actions[-1]
            raise CliError(f"{flag} applies to {names}, not to {args.action}")
    study = load_study(args.file)
    out = Path(args.out or f"runs/{study.name}")
    only = args.only.split(",") if args.only else None
    if args.action == "show":
        print(json.dumps(study_dict(study), indent=1))
        return 0
    if args.action == "status":
        print(study_status(study, out))
        return 0
    if args.action == "save":
        dest, n = save_progress(study, out, args.to)
        print(f"saved {n} files of {out} to {dest} (commit it; `experiment run` restores it)")
        return 0
    if args.action == "restore":  # what run does first; alone, for a run at another commit
        restored = restore_progress(study, out, args.to)
        if not restored:
            where = args.to or pack_path(study)
            raise CliError(f"nothing restored: {out} holds a run already, or {where} is missing")
        print(f"restored {restored.get('files')} files into {out} (saved {restored.get('saved')})")
        return 0
    if args.action == "run":
        if env_mismatch(study):
            reexec_with_env(study)  # does not return
        restored = restore_progress(study, out)
        if restored:
            changed = restored.get("study_sha256") != study.sha256
            print(
                f"restored {restored.get('files')} files into {out} from "
                f"{pack_path(study)} (saved {restored.get('saved')})"
                + (
                    "; the study file changed since: each run checks its settings"
                    if changed
                    else ""
                )
            )
        if only:
            restrict_study(study, only)  # checks the keys before any run starts
        try:
            run_study(study, out, workers=args.workers, only=only, meta_only=args.meta_only)
            if args.meta_only:
                print(f"meta-training of {study.name} done in {out}")
                return 0
        except KeyboardInterrupt:
            print(f"interrupted: saved; `cmaml-ros experiment run {args.file}` resumes")
            return 130
    if args.action == "export":
        if not args.to:
            raise CliError("export needs --to DIR (e.g. results/<study>)")
        dest = export_study(study, out, args.to)
        print(f"exported {study.name} to {dest} (REPORT.md, figures, gzipped CSVs)")
        return 0
    # report --only: a view of some jobs, e.g. of a study still running: printed, not written
    if only:
        part = restrict_study(study, only)
        print(study_report(part, out, figures=False, write=False))
        print(f"(only {args.only}: printed; nothing written to {out})")
        return 0
    print(study_report(study, out))
    print(f"wrote {out / 'REPORT.md'}")
    return 0


_EXPERIMENT_OPTIONS = {
    "workers": ("run",),
    "only": ("run", "report"),
    "meta_only": ("run",),
    "to": ("export", "save", "restore"),
}


def register(sub) -> None:

    p = sub.add_parser(
        "experiment",
        help="studies as data: run a study file's jobs (resumable), report its tables and "
        "verdicts, export its results",
    )
    p.add_argument(
        "action",
        choices=["run", "report", "export", "show", "status", "save", "restore"],
        help="status: what of the run directory is done (a run resumes from there); save: pack "
        "an unfinished run directory into results/<study>/progress.tar.gz, which run restores "
        "into a run directory that does not exist (restore: that step alone)",
    )
    p.add_argument("file", help="the study file (YAML; see cmaml_ros/studies/study.py)")
    p.add_argument("--out", help="the study's run directory (default: runs/<study name>)")
    p.add_argument(
        "--workers", type=int, help="run: parallel workers or training runs (default: the study's)"
    )
    p.add_argument(
        "--only",
        help="run: comma-separated job keys (inits, train, bench) to run (default: all); "
        "report: the tables of these jobs alone, printed and not written (e.g. while the "
        "others still run)",
    )
    p.add_argument("--meta-only", action="store_true", help="run: meta-training alone")
    p.add_argument(
        "--to",
        help="export: the results folder to write (e.g. results/<study>); save, restore: the "
        "pack (default: progress.tar.gz beside the study file)",
    )
    p.set_defaults(func=cmd_experiment)
