"""The ingest stage: one line of videos.txt (a video file or an image folder) to sampled, resized frames."""
