"""The paper, sections 2.2-2.6: a job's label map and annotations -> heightmap G in [0, 1]."""
