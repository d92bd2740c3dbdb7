"""The instructor's tools: the student edition and repository, and grading in a sandbox. Neither the library,
nor `course/`, nor `exercises/` (the learner's side) imports this layer."""
