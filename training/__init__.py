"""patchpose training: PyTorch, rendering and data synthesis. Imports ``service``; never the reverse."""
