"""Command alias: ``python -m fts_control.identify`` (and ``ros2 run fts_control identify``).

``--offline`` runs :mod:`fts_control.tools.identify` on the simulated plant; ``--ros`` runs
:mod:`fts_control.ros.identify_node` through a running drive's topics (the same sweep and fit).
"""
import sys


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros" in argv:
        from fts_control.ros.identify_node import main as ros_main
        return ros_main(argv)
    if "--offline" not in argv and not {"-h", "--help"} & set(argv):
        print("error: choose --offline (the simulated plant, in this process) or --ros (a running drive's "
              "topics: the simulator node or a rig's drive)", file=sys.stderr)
        return 2
    from fts_control.tools.identify import main as offline_main
    return offline_main(argv)


if __name__ == "__main__":
    sys.exit(main())
