"""`cmaml-ros action`: fine-tuning as an action: send a goal.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import CliError


def cmd_action_send_goal(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    if args.updates < 1:
        raise CliError(f"--updates must be >= 1, got {args.updates}")
    status, _ = clients.finetune_goal(
        args.action_name,
        args.task,
        args.updates,
        from_init=args.from_init,
        cancel_after=args.cancel_after,
        timeout_s=args.timeout,
    )
    if status == "succeeded" or (status == "canceled" and args.cancel_after is not None):
        return 0
    return 130 if status == "canceled" else 1


def register(sub) -> None:
    p = sub.add_parser(
        "action", help="fine-tuning as an action (learner_node action:=true): send-goal NAME"
    )
    asub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    q = asub.add_parser(
        "send-goal",
        help="send a Finetune goal, print its feedback per update and its result "
        "(Ctrl-C cancels: the learner saves and ends the goal)",
    )
    q.add_argument("action_name", metavar="NAME", help="the action, e.g. /finetune")
    q.add_argument("--task", type=int, default=-1, help="a task of the sims' suite (-1: theirs)")
    q.add_argument("--updates", type=int, required=True, help="policy updates to make")
    q.add_argument("--from-init", action="store_true", help="start from the initialisation again")
    q.add_argument(
        "--cancel-after", type=int, metavar="N", help="cancel once N updates have reported"
    )
    q.add_argument("--timeout", type=float, default=10.0, help="for the server to answer")
    q.set_defaults(func=cmd_action_send_goal)
