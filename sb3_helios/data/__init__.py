"""Kitchen play data: the scripted controller and skills, and Minari dataset collection."""
