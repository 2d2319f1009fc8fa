import warnings

# gymnasium-robotics warns about Adroit reward changes at import; it says nothing about our envs.
warnings.filterwarnings("ignore", message=".*Adroit.*")
