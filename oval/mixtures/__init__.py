"""Training-task mixtures: ADD and EDIT-REMOVE examples built from pseudo-labels, their statistics and scores."""
