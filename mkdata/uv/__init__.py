"""The shared UV texture space: layouts, their rasterization, and semantic region masks."""
