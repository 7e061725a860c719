"""mre_sim: quarter-car + MRE absorber plant simulator and road profiles."""
