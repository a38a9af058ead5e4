"""Reading portraits and label maps; writing EXR layers and PNG previews."""
