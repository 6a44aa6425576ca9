"""What a run leaves and shows: run folders and their files (results), the Rerun recording and
its scene, the figures, the viewer and the live dashboard."""
