"""``sail-rig demo``: the main job on simulated hardware (filled in as the layers land)."""

NAME = "demo"
HELP = "Run the main job on the simulated rig."


def add_arguments(parser):
    parser.add_argument("--seed", type=int, default=1, help="noise seed")


def run(args) -> int:
    print("sail-rig demo: nothing to run yet")
    return 0
