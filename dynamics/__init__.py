"""Pure math on arrays: GMM/EM, GMR, SEDS, DS integration, coupled DS, metrics, model files."""
