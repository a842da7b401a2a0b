"""What both processes read: mission files, paths, vessel and run settings."""
