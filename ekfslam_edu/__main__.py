"""Command line: ``python -m ekfslam_edu {run,simulate,bench,consistency} …``.

Each subcommand lives in the module that holds its idea and parses its own arguments, so
``python -m ekfslam_edu run --help`` shows that command's options.
"""

from __future__ import annotations

import importlib
import sys

from ekfslam_edu.util.cli import EXIT_BAD_INPUT, run_command

COMMANDS = {
    "run": ("ekfslam_edu.runs.commands", "EKF-SLAM on a recorded run: frames → ArUco → filter, summary and figure"),
    "simulate": ("ekfslam_edu.runs.simulate", "regenerate a recorded run (the bundled data/room is seed 0)"),
    "bench": ("ekfslam_edu.runs.bench", "per-step time of the textbook filter vs EKFSLAM vs one copy of Σ"),
    "consistency": ("ekfslam_edu.evaluation.monte_carlo", "NEES/NIS over Monte Carlo runs of the pure-model simulation"),
    "student-edition": ("ekfslam_edu.instructor.student_edition", "write the student notebooks: solutions replaced by stubs"),
    "student-repo": ("ekfslam_edu.instructor.student_repo", "create or refresh the student repository (its own git history)"),
    "grade": ("ekfslam_edu.instructor.grade", "grade a class: run each learner's notebooks, check their functions, write a CSV"),
    "fit-noise": ("ekfslam_edu.runs.fit_noise", "fit odometry k and measurement noise of an MR.CLAM robot against Vicon"),
    "calibrate": ("ekfslam_edu.vision.calibration", "calibrate a camera from ChArUco photos, write camera.json"),
    "detect": ("ekfslam_edu.vision.detect", "ArUco markers in one image: id, refined corners, pose (JSON)"),
}


def usage() -> str:
    lines = ["usage: python -m ekfslam_edu COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<12} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "python -m ekfslam_edu COMMAND --help shows a command's options."]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Dispatch to the command's ``cli``. Every failure is one ``error: <file or argument>: <what>`` line on
    stderr and a non-zero exit (2 for bad input, 130 after Ctrl-C), never a traceback for bad input."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: {name}: unknown command (commands: {', '.join(COMMANDS)}; "
              "python -m ekfslam_edu --help lists them)", file=sys.stderr)
        return EXIT_BAD_INPUT
    module = importlib.import_module(COMMANDS[name][0])
    return run_command(module.cli, rest)


if __name__ == "__main__":
    sys.exit(main())
