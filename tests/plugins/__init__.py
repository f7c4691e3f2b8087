"""Extensions defined outside the package, named by import path in the tests' sweep configs."""
