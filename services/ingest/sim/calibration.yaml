# Sensor-model and material constants of the yard simulator, fitted against real Ouster recordings.
# bench/bench_sim_real.py measures both sides the same way (a ground-plane fit splits each frame into ground
# and 0.3-3 m above it) and prints them side by side. Real figures quoted below come from:
#   R1  pose_delta_1_128.osf, sensor 0 (OS-0-128, 2048x10, FW 3.2): a road between trees, sensor upside down
#   R2  pose_delta_1_128.osf, sensor 1 (OS-1-128, 2048x10, FW 3.2): the same road, pitched about 16 deg
#   R3  OS-0-128-U1_v2.3.0_1024x10.pcap (OS-0-128, 1024x10, FW 2.3): a street with cars, houses and trees
# Reflectivity percentiles p5/p25/p50/p75/p95 over valid returns (measured for this file):
#   all returns   R1 1/3/8/14/25   R2 1/5/10/17/26   R3 1/4/9/21/48
#   ground        R1 3/7/11/16/25  R2 4/9/14/20/25   R3 1/3/5/7/16   (asphalt roads, ranges 5-10 m median)
#   above ground  R1 1/1/4/11/23   R2 1/4/6/12/25    R3 1/1/5/20/48  (trees, cars, houses)
#   retroreflective (> 100) share of returns: R1 0.01 %, R2 0.34 %, R3 0.38 %
# Valid-return share: R1 42 %, R2 54 %, R3 74 % of pixels; no return under 0.54 m (R1, R2), 0.24 m (R3).

reflectivity:
  # Ouster reflectivity is range-compensated but not incidence-compensated: a diffuse target reads
  # 100 * albedo * cos(incidence)^cos_exponent (1 = Lambertian), times a lognormal speckle.
  cos_exponent: 1.0
  # speckle: ln-sigma of the multiplicative spread of one surface. R2 asphalt p75/p25 = 20/9 ~ 2.2, of
  # which about half is material (patches, wear) and incidence; the rest, ln(2.2)/1.35/1.6 ~ 0.35, is this.
  speckle_sigma: 0.35
  # Retroreflectors read retro_value +- retro_sigma (clipped to 101-255).
  retro_sigma: 12.0
  # Foliage that only partly fills the beam reads darker than its albedo: R1/R2 trees read 1-12 (p5-p75)
  # although leaf NIR albedo is ~0.4; the factor below multiplies the diffuse value of leafy hits.
  partial_fill: 0.25

detection:
  min_range_m: 0.5            # R1/R2: no return under 0.54 m (the OS0 datasheet's 0.5 m minimum)
  fade_albedo: 0.10           # a 10 % target fades out around fade_range_m (OS0-128 datasheet)
  fade_range_m: 35.0
  retro_gain: 30.0            # retroreflectors return as much signal as a diffuse target of 30 x albedo
  dropout: 0.003              # random missing returns
  leafy_detect: 0.7           # a beam in foliage gives a return this often (partial fill, edges)
  leafy_depth_m: 0.15         # mean depth into a leaf clump where the return comes from
  grazing_cos: 0.12           # below this incidence cosine returns fade out (R2: road dropouts beyond ~30 m)
  near_blind_m: 0.9           # 0.5-0.9 m: returns only from bright surfaces (R1 near-range returns read 1-3)

range_noise:
  sigma_floor_m: 0.015        # OS0-128 datasheet: +-1.5 cm at high SNR (lambertian, 1-15 m)
  sigma_low_snr_m: 0.085      # grows to ~10 cm near the detection threshold
  ground_texture_m: {asphalt: 0.004, concrete: 0.003, gravel: 0.015, grass: 0.06, paint: 0.002}

mixed_pixels:
  # A beam that straddles a depth edge (neighbour columns > min_gap_m apart) returns, with probability p,
  # a range between the two surfaces (the "veil" behind object edges in R1/R3), or nothing (p_drop).
  min_gap_m: 0.5
  p_mix: 0.35
  p_drop: 0.25

specks:
  # Dust and rain: isolated returns in the air, mostly near the sensor, reading low (R1/R3 show single
  # near returns at reflectivity 1-3). Per-pixel probability; rain also wets the ground (albedo x wet_ground).
  dust_p: 0.0004
  rain_p: 0.003
  rain_share_of_yards: 0.2
  wet_ground: 0.55
  range_m: [0.6, 12.0]
  reflectivity: [1, 4]

# Material albedo ranges [lo, hi] (drawn per object from the yard seed). Chosen so that the simulated
# ground and above-ground reflectivity percentiles land on the real ones above (see bench_sim_real.py).
materials:
  asphalt: [0.12, 0.22]
  asphalt_patch: [0.18, 0.30]
  concrete: [0.22, 0.35]
  gravel: [0.12, 0.24]
  grass: [0.10, 0.20]        # grass blades partly fill the beam too (R1 verge 3-10)
  paint: [0.65, 0.95]        # road paint, diffuse (R3 zebra crossing reads 30-60 at grazing incidence)
  kerb: [0.18, 0.30]
  building: [0.05, 0.28]     # R3 house fronts 15-48 (near-normal incidence)
  wall: [0.06, 0.25]
  steel: [0.06, 0.25]
  painted_steel: [0.05, 0.35]
  wood: [0.15, 0.35]
  cardboard: [0.15, 0.40]
  wrap: [0.05, 0.45]         # stretch-wrapped loads
  cloth: [0.03, 0.35]
  skin: [0.15, 0.35]
  vest: [0.35, 0.60]         # fluorescent vest fabric
  car_paint: [0.02, 0.40]    # R3 cars read 2-20; black cars barely return
  glass: [0.01, 0.03]
  tyre: [0.01, 0.03]
  bark: [0.05, 0.15]
  leaves: [0.30, 0.50]       # times partial_fill above
  plastic: [0.10, 0.50]
retro:
  vest_tape: [190, 250]
  paint: [110, 150]
  sign: [150, 220]
