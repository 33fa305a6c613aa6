"""Evaluation metrics (paper section 5), pure numpy: image and light metrics (`light`) and
trajectory accuracy (`trajectory`: ATE, RPE)."""
