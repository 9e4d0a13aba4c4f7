"""A minimal fleet-adapter loop on the RobotAPI: send one robot to a goal and report
its progress until it arrives (the vehicle itself runs `vehicle-bridge`, or any
Zenoh / HTTP vehicle).

    python examples/fleet_adapter.py --url http://127.0.0.1:8080 --token secret --robot r1 --goal 3 1
"""

import argparse
import time

from pursuit_client.fleet_adapter import RobotAPI


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", default="http://127.0.0.1:8080")
    ap.add_argument("--token", default=None)
    ap.add_argument("--robot", required=True)
    ap.add_argument("--goal", nargs=2, type=float, required=True, metavar=("X", "Y"))
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    api = RobotAPI(args.url, password=args.token)
    if not api.connected:
        raise SystemExit(f"service at {args.url} is not ready")
    if not api.navigate(args.robot, list(args.goal)):
        raise SystemExit("navigate was refused")
    start = time.monotonic()
    while not api.navigation_completed(args.robot):
        if time.monotonic() - start > args.timeout:
            api.stop(args.robot)
            raise SystemExit("timed out; stopped")
        print(f"position {api.position(args.robot)}  remaining {api.navigation_remaining_duration(args.robot):.1f} s")
        time.sleep(1.0)
    print("arrived at", api.position(args.robot))


if __name__ == "__main__":
    main()
