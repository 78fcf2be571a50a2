"""The vitaceval application: service, pages, jobs and the command line."""
