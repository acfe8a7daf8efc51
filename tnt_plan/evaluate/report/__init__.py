"""Output: drive reports on disk, figures, videos."""
