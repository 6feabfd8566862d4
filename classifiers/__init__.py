"""Geometric features of a reconstructed clip and the XGBoost + random forest + CatBoost ensemble."""
