"""Camera calibration loaders (Kalibr camchain, OpenCV FileStorage, OCamCalib)."""
