"""The navigation core: earth model, strapdown mechanisation, the error-state EKF and its
measurement models, alignment, the aiding sources and the fixed-rate navigator that drives them."""
