"""Subject calibration: the reference-pose fit (``fit``) and the subject folder (``subject``)."""
