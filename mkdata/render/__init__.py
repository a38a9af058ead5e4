"""Rasterization, image -> UV unwrapping and UV -> image render-back."""
