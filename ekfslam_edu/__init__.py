"""ekfslam_edu — EKF-SLAM with known data association, taught step by step.

The package is layered; each subpackage imports only from the ones listed before it:

- :mod:`~ekfslam_edu.util`        atomic writes, the one-line command errors, argument checks
- :mod:`~ekfslam_edu.models`      geometry (SE(2)/SE(3)), the odometry (eq. 1-4) and range-bearing (eq. 10-20) models, typed noise models
- :mod:`~ekfslam_edu.filter`      :class:`EKFSLAM`, its spec and linearisations, bias block, kernels, the literal textbook filter
- :mod:`~ekfslam_edu.association` compatibility, known / nearest-neighbour / JCBB association, provisional landmarks
- :mod:`~ekfslam_edu.vision`      camera, ArUco front end, calibration, image model, renderer, photo twin
- :mod:`~ekfslam_edu.datasets`    the room run, MR.CLAM, the simulator
- :mod:`~ekfslam_edu.evaluation`  metrics, summaries, noise fits, Monte Carlo, association scores, plotting
- :mod:`~ekfslam_edu.runs`        the one run loop, its event sources, the report and the commands
- :mod:`~ekfslam_edu.course`      widgets, the student edition, grading and the chapters' studies
- :mod:`~ekfslam_edu.exercises`   the checks of the notebooks' exercises

Importing the package has no side effects; submodules are imported on use.
"""

__version__ = "0.1.0"

from ekfslam_edu.filter.slam import EKFSLAM, ObservationRefused, UpdateResult  # noqa: E402  (the public face)

__all__ = ["EKFSLAM", "ObservationRefused", "UpdateResult", "__version__"]
