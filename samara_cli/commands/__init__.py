"""One module per CLI command. Each defines a click command ``cmd``; heavy imports
(numpy, pyarrow, scipy) happen inside the command function, never at module level."""
