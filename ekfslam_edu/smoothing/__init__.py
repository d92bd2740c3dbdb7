"""The filter's data as a factor graph, solved by GTSAM: batch (Levenberg–Marquardt), incremental (iSAM2) and
fixed-lag. ``graph`` builds the factors with the filter's own noise models, ``solve`` solves and marginalises,
``estimators`` re-solves a filter's run for ``run --estimator``. gtsam is imported only here."""
