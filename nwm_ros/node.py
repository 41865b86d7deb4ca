"""Entry point of `nwm_node`."""

import sys


def main() -> int:
    print("nwm_node: the serving node is not built yet (tracked in the node issue); "
          "nwm_msgs and the nwm CLI are ready", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
