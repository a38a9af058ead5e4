"""Statistical makeup models of a dataset (PCA, out of core) and reconstruction with them."""

from mkdata.model.makeup_model import KINDS, MakeupModel, fit_dataset
from mkdata.model.pca import TexturePCA

__all__ = ["KINDS", "MakeupModel", "TexturePCA", "fit_dataset"]
