"""``python -m orchestrator COMMAND [ARGS]``: the orchestrator's commands without the
``eyegrasp`` console script (used by ``eyegrasp up --detach`` for its background
supervisor)."""

import sys

from orchestrator import cli

COMMANDS = {"up": cli.up_main, "down": cli.down_main, "status": cli.status_main,
            "logs": cli.logs_main, "demo": cli.demo_main, "collect": cli.collect_main,
            "eval": cli.eval_main}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        print(f"usage: python -m orchestrator {{{','.join(COMMANDS)}}} [ARGS]", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(COMMANDS[sys.argv[1]](sys.argv[2:]))
