"""The report's References section and the links from its prose to it.

:data:`SEEDS` holds the five source documents (``shared/seeds/``, docs/architecture.md "Citation
key"), each with the fullest citation its own OCR text supports: what the text does not print
(authors, year, journal, DOI) is said to be missing, never filled in. :data:`METHODS` holds the
published methods and software nmes relies on; a citation a seed's reference list prints is
quoted from it exactly (``source`` says which), the others are standard citations, given without
volume or pages where those were not certain. ``*…*`` in a citation marks italics.

:data:`SEED_CITATION` finds the seed citations the report's prose writes ("seed 003 §4.4.4",
"seeds 000 and 003", "(cf. 000 Fig. 3B)", "000 App. A"); :data:`METHOD_CITATION` finds
unambiguous method citations ("Winter 1990", "Delp et al. (1990)", "Greenhouse–Geisser", "Holm",
"Kellis & Baltzopoulos"). :func:`link_citations` turns both into ``<a class="cite"
href="#ref-KEY">`` links; :func:`references_html` writes the section they point to, with
``<li id="ref-KEY">`` anchors (the report's DOM contract, issue 12).
"""

from __future__ import annotations

import html
import re

__all__ = ["SEEDS", "METHODS", "SEED_CITATION", "METHOD_CITATION", "anchor", "cited_keys",
           "cited_seeds", "link_citations", "method_key", "references_html", "seed_numbers"]

_NOT_GIVEN = "not given in the seed text"

#: The source documents, key ``seed-NNN``. ``citation``: the one-line citation the report prints.
SEEDS: dict[str, dict[str, str]] = {
    "seed-000": {
        "file": "000_74ee7c450a6a940c.txt",
        "authors": f"{_NOT_GIVEN}",
        "year": f"{_NOT_GIVEN} (the latest work it cites is from 2003)",
        "title": "Musculo-skeletal modelling of NMES-evoked knee extension in spinal cord injury",
        "published": f"journal article; journal, volume and pages {_NOT_GIVEN}",
        "doi": _NOT_GIVEN,
        "citation": ("Authors and year not given in the seed text (the latest work it cites is "
                     "from 2003). *Musculo-skeletal modelling of NMES-evoked knee extension in "
                     "spinal cord injury.* Journal article; journal, volume, pages and DOI not "
                     "given in the seed text. Seven SCI subjects, tested under the University of "
                     "Sydney Human Ethics Committee (§3); it refers to Sinclair (2001) for "
                     "details."),
        "takes": ("the quadriceps Hill model (App. A, Eq. 2–6 and the constants table), "
                  "tendon slack-length fitting, the moment-arm refit (Eq. 1), the Hill-constant "
                  "refit, the Delp vs Stephenson force–length comparison (Tables 1–2, "
                  "Figs. 3–8), passive torque vs velocity, the 7 % current-deviation rule"),
    },
    "seed-001": {
        "file": "001_2b0bf2485442023c.txt",
        "authors": "Tobias Siebert, Christian Rode, Walter Herzog, Olaf Till, Reinhard Blickhan",
        "year": "2007 (published online 30 November 2007)",
        "title": ("Nonlinearities make a difference: comparison of two common Hill-type models "
                  "with real muscle"),
        "published": (f"Springer-Verlag journal article; journal, volume and pages {_NOT_GIVEN}"),
        "doi": _NOT_GIVEN,
        "citation": ("Siebert, T., Rode, C., Herzog, W., Till, O., Blickhan, R., 2007. "
                     "*Nonlinearities make a difference: comparison of two common Hill-type models "
                     "with real muscle.* © Springer-Verlag 2007; received 9 August 2007, accepted "
                     "25 October 2007, published online 30 November 2007. Journal, volume, pages "
                     "and DOI not given in the seed text."),
        "takes": ("a second Hill-model family: piecewise-linear force–length (Eq. 2), Hill "
                  "hyperbola with curvature (Eq. 3), first-order activation (Eq. 4), "
                  "exponential–linear SEC (Eq. 5), exponential PEC (Eq. 8), the [CC+SEC] and [CC] "
                  "arrangements (Eq. 6–10), parameter Tables 2–3"),
    },
    "seed-002": {
        "file": "002_8a30b25972f69b84.txt",
        "authors": _NOT_GIVEN,
        "year": f"{_NOT_GIVEN} (the latest work it cites is from 1997)",
        "title": (f"{_NOT_GIVEN} (the text opens at the abstract; the subject is gait simulation "
                  "with Hill-type musculotendon actuators and the stress in the tibia)"),
        "published": f"doctoral dissertation (\"this dissertation\"); institution {_NOT_GIVEN}",
        "doi": _NOT_GIVEN,
        "citation": ("Author, year, title and institution not given in the seed text (it opens "
                     "at the abstract; the latest work it cites is from 1997). A doctoral "
                     "dissertation on gait simulation with Hill-type musculotendon actuators and "
                     "the stress in the tibia: a seven-link model driven by muscle groups "
                     "(Ch. V–VI, after Yamaguchi's dissertation), the musculotendon model "
                     "(Ch. III–IV), finite element analysis of the tibia (Ch. VII)."),
        "takes": ("a fourth model family: the Zajac-style dimensionless musculotendon model "
                  "(Ch. IV) — generic curves scaled by F0, L0, α0 and tendon slack length, the "
                  "tendon force–strain curve (Eq. 4.1), contraction dynamics (Eq. 4.3–4.14), "
                  "bilinear activation dynamics (Eq. 4.15–4.16)"),
    },
    "seed-003": {
        "file": "003_6f800e9790d6df6d.txt",
        "authors": ("Sinclair, as the seeds' README names the author; the chapter itself "
                    "prints no author"),
        "year": f"{_NOT_GIVEN} (the latest work it cites is from 1997)",
        "title": (f"thesis title {_NOT_GIVEN}; the chapter has sections 4.1 Introduction, "
                  "4.2 Computer Simulations, 4.3 Knee Extension Experiments, "
                  "4.4 Cycling Experiments"),
        "published": ("Chapter 4 of a thesis; experiments at The University of Sydney (its "
                      "Human Ethics Committee, §4.3.2, §4.4.2)"),
        "doi": _NOT_GIVEN,
        "citation": ("Sinclair (author as the seeds' README names it; the chapter prints no "
                     "author, title page or year; the latest work it cites is from 1997). "
                     "Chapter 4 of a thesis: 4.2 Computer Simulations, 4.3 Knee Extension "
                     "Experiments, 4.4 Cycling Experiments. The University of Sydney. Seed 000 "
                     "cites \"Sinclair, P.J., 2001. Forward dynamic modelling of cycling for "
                     "people with spinal cord injury. Ph.D. Thesis, The University of Sydney\" "
                     "for the "
                     "same subjects' experiments, which is probably this thesis; the chapter does "
                     "not say so."),
        "takes": ("the main specification: the cycling model (§4.2: kinematic, muscle and "
                  "kinetic sub-models, activation with delay), the Biodex calibration, protocol, "
                  "timing parameters (Tables 4.3.6.1–4.3.6.2), weight, passive and net torque "
                  "and statistics (§4.3.3–4.3.8), the cycling data reduction (§4.4: 320° switch "
                  "synchronisation, spline resampling, pedal-potentiometer gap, 10 Hz zero-lag "
                  "Butterworth after residual analysis, pedal forces, crank torque, power, "
                  "peak-firing-angle regression with error propagation, Pearson comparison of "
                  "measured and modelled crank torque)"),
    },
    "seed-004": {
        "file": "004_2ff183b64e817655.txt",
        "authors": "Koen K. Lemaire, Guus C. Baan, Richard T. Jaspers, A.J. Knoek van Soest",
        "year": "2016 (first posted online 19 February 2016)",
        "title": ("Comparison of the validity of Hill and Huxley muscle tendon complex models "
                  "using experimental data obtained from rat m. Soleus in situ"),
        "published": (f"Journal of Experimental Biology, advance article; volume and pages "
                      f"{_NOT_GIVEN}"),
        "doi": "10.1242/jeb.128280",
        "citation": ("Lemaire, K.K., Baan, G.C., Jaspers, R.T., van Soest, A.J.K., 2016. "
                     "Comparison of the validity of Hill and Huxley muscle tendon complex models "
                     "using experimental data obtained from rat m. Soleus in situ. *Journal of "
                     "Experimental Biology*, advance article, first posted online 19 February "
                     "2016 (volume and pages not given in the seed text). doi:10.1242/jeb.128280"),
        "takes": ("a third model family: quadratic SEE and PEE (Eq. 3), 4th-order force–length "
                  "(Eq. 4), calcium activation (Eq. 5–6), the van Soest Hill model (Eq. 7), the "
                  "two-state Huxley cross-bridge model by the method of characteristics "
                  "(Eq. 8–14)"),
    },
}

_Q000 = "seed 000's reference list, quoted exactly"
_Q001 = "seed 001's reference list, quoted exactly"
_STD = "standard citation (not in the seeds' reference lists)"

#: Published methods and software, key ``firstauthor[-secondauthor]-year``. ``source``: where the
#: citation text comes from; ``used_for``: where nmes uses it.
METHODS: dict[str, dict[str, str]] = {
    # --- muscle model (docs/model.md; pipeline/muscle/) ---
    "hill-1938": {
        "citation": ("Hill AV (1938) The heat of shortening and the dynamic constants of muscle. "
                     "Proc R Soc Lond 126:136–195"),
        "source": _Q001,
        "used_for": ("the force–velocity hyperbola of the muscle model (000 Eq. 6, "
                     "003 Eq. 4.2.2.1), pipeline/muscle/curves.py"),
    },
    "stern-1974": {
        "citation": ("Stern, J.T., 1974. Computer modelling of gross muscle dynamics. "
                     "*Journal of Biomechanics* 7, 411–428."),
        "source": _Q000,
        "used_for": ("Hill's equation solved for fibre velocity (003 Eq. 4.2.2.1), "
                     "pipeline/muscle/curves.py fibre_velocity"),
    },
    "pierrynowski-morrison-1985": {
        "citation": ("Pierrynowski, M.R., Morrison, J.B., 1985. Length and velocity patterns of "
                     "the human locomotor muscles. In: Winter, D.A., Norman, R.W., Wells, R.P., "
                     "Hayes, K. (Eds.), *Biomechanics IX-A*, International Series on "
                     "Biomechanics, vol. 5A. Human Kinetics, Champaign."),
        "source": _Q000,
        "used_for": ("the default Hill constants a = 0.35·F0, b = 2.25·l_fo/s (000 App. A) and "
                     "the lengthening branch (003 Eq. 4.2.2.2), pipeline/muscle/params.py"),
    },
    "delp-1990": {
        "citation": ("Delp, S.L., Loan, J.P., Hoy, M.G., Zajac, F.E., Topp, E.L., Rosen, J.M., "
                     "1990. An interactive graphics based model of the lower extremity to study "
                     "orthopaedic surgical procedures. *IEEE Transactions on Biomedical "
                     "Engineering* 37, 757–767."),
        "source": _Q000,
        "used_for": ("the default active force–length curve (natural cubic spline of its points, "
                     "pipeline/muscle/curves.py) and the hamstring and gluteal architecture of "
                     "the cycling model, docs/model.md"),
    },
    "stephenson-1989": {
        "citation": ("Stephenson, D.G., Stewart, A.W., Wilson, G.J., 1989. Dissociation of force "
                     "from myofibrillar MgATPase and stiffness at short sarcomere lengths in rat "
                     "and toad skeletal muscle. *Journal of Physiology* 410, 351–366."),
        "source": _Q000,
        "used_for": ("the narrower sarcomere-based force–length curve of 000 §5.4 (Fig. 6), "
                     "pipeline/muscle/params.py SarcomereParams"),
    },
    "walker-schrodt-1974": {
        "citation": ("Walker, S.M., Schrodt, G.R., 1974. I segment length and thin filament "
                     "periods in skeletal muscle fibers of the rhesus monkey and the human. "
                     "*Anatomical Record* 178, 63–82."),
        "source": _Q000,
        "used_for": ("the human thick and thin filament lengths of the sarcomere force–length "
                     "curve, pipeline/muscle/params.py SarcomereParams"),
    },
    "gordon-huxley-julian-1966": {
        "citation": ("Gordon, A.M., Huxley, A.F., Julian, F.J., 1966. The variation in isometric "
                     "tension with sarcomere length in vertebrate muscle fibres. *Journal of "
                     "Physiology* 184, 170–192."),
        "source": _STD,
        "used_for": ("the filament-overlap geometry of the sarcomere force–length curve, "
                     "pipeline/muscle/params.py SarcomereParams"),
    },
    "sinclair-2001": {
        "citation": ("Sinclair, P.J., 2001. Forward dynamic modelling of cycling for people with "
                     "spinal cord injury. Ph.D. Thesis, The University of Sydney. "
                     "<http://adt.caul.edu.au/>."),
        "source": _Q000,
        "used_for": ("where 000 §5.4 puts the sarcomere force–length formulae, which the seeds "
                     "do not reproduce (nmes reconstructs them, docs/model.md); probably the "
                     "thesis of which seed 003 is Chapter 4"),
    },
    "burkholder-lieber-2001": {
        "citation": ("Burkholder, T.J., Lieber, R., 2001. Sarcomere length operating range of "
                     "vertebrate muscles during movement. *Journal of Experimental Biology* 204, "
                     "1529–1536."),
        "source": _Q000,
        "used_for": ("the 2.64 µm optimal human sarcomere length behind the optimum fibre "
                     "lengths (000 App. A, note a) and the sarcomere curve"),
    },
    "wickiewicz-1983": {
        "citation": ("Wickiewicz, T.L., Roy, R.R., Powell, P.L., Edgerton, V.R., 1983. Muscle "
                     "architecture of the human lower limb. *Clinical Orthopedics and Related "
                     "Research* 179, 275–283."),
        "source": _Q000,
        "used_for": ("the optimum fibre lengths of vastus and rectus femoris (000 App. A), "
                     "pipeline/muscle/params.py default_quadriceps"),
    },
    "pierrynowski-1995": {
        "citation": ("Pierrynowski, M.R., 1995. Analytical representation of muscle line of "
                     "action and geometry. In: Allard, P., Stokes, I.A.F., Blanche, J.P. (Eds.), "
                     "*Three-Dimensional Analysis of Human Movement*. Human Kinetics, Champaign, "
                     "pp. 215–256."),
        "source": _Q000,
        "used_for": ("the resting pennation angles and the 5.04 : 1 vastus : rectus femoris "
                     "strength ratio (000 App. A), pipeline/muscle/params.py"),
    },
    "kellis-baltzopoulos-1999": {
        "citation": ("Kellis, E., Baltzopoulos, V., 1999. In vivo determination of the patella "
                     "tendon and hamstrings moment arms in adult males during submaximal knee "
                     "extension and flexion using videofluoroscopy. *Clinical Biomechanics* 14, "
                     "118–124."),
        "source": _Q000,
        "used_for": ("the default quadriceps moment arm–knee angle quadratic (000 Eq. 2), "
                     "pipeline/muscle/params.py KELLIS_BALTZOPOULOS"),
    },
    "hawkins-hull-1990": {
        "citation": ("Hawkins, D., Hull, M.L., 1990. A method for determining lower extremity "
                     "muscle–tendon lengths during flexion/extension movements. *Journal of "
                     "Biomechanics* 23, 487–494."),
        "source": _Q000,
        "used_for": ("the anatomical muscle–tendon lengths 000 App. A takes from it (its "
                     "numbers are not in the seeds; nmes's choice is in docs/model.md)"),
    },
    "visser-1990": {
        "citation": ("Visser, J.J., Hoogkamer, J.E., Bobbert, M.F., Huijing, P.A., 1990. Length "
                     "and moment arm of human leg muscles as a function of knee and hip-joint "
                     "angles. *European Journal of Applied Physiology and Occupational "
                     "Physiology* 61, 453–460."),
        "source": _Q000,
        "used_for": ("the rectus femoris hip moment arm (0.041 m) and the constant hamstring "
                     "knee arm, pipeline/muscle/params.py, docs/model.md"),
    },
    "nemeth-ohlsen-1985": {
        "citation": ("Németh, G., Ohlsén, H., 1985. In vivo moment arm lengths for hip extensor "
                     "muscles at different angles of hip flexion. *Journal of Biomechanics* 18, "
                     "129–140."),
        "source": _STD,
        "used_for": ("the hamstring and gluteal hip moment arms (0.065 m) of the cycling model, "
                     "pipeline/muscle/params.py"),
    },
    "zajac-1989": {
        "citation": ("Zajac, F.E., 1989. Muscle and tendon: properties, models, scaling, and "
                     "application to biomechanics and motor control. *CRC Critical Reviews in "
                     "Biomedical Engineering* 17, 359–411."),
        "source": _Q000,
        "used_for": ("the linear tendon with 3.3 % strain at F0 (000 App. A), "
                     "pipeline/muscle/curves.py, and seed 002's dimensionless musculotendon model"),
    },
    "pandy-1990": {
        "citation": ("Pandy, M.G., Zajac, F.E., Sim, E., Levine, W.S., 1990. An optimal control "
                     "model for maximum-height human jumping. *Journal of Biomechanics* 23, "
                     "1185–1198."),
        "source": ("standard citation; seeds 002 and 003 cite \"Pandy et al. (1990)\" without a "
                   "reference list, identified as this paper"),
        "used_for": ("the first-order activation dynamics that 003 Eq. 4.2.2.4 adapts, "
                     "pipeline/muscle/params.py ActivationParams"),
    },
    "carroll-1989": {
        "citation": ("Carroll, S.G., Triolo, R.J., Chizeck, H.J., Kobetic, R., Marsolais, E.B., "
                     "1989. Tetanic responses of electrically stimulated paralyzed muscle at "
                     "varying interpulse intervals. *IEEE Transactions on Biomedical "
                     "Engineering* 36, 644–653."),
        "source": _Q000,
        "used_for": ("the size of the default activation delays (tens of ms), "
                     "pipeline/muscle/params.py ActivationParams"),
    },
    # --- signals and cycling data reduction (docs/methods.md §5–6) ---
    "butterworth-1930": {
        "citation": ("Butterworth, S., 1930. On the theory of filter amplifiers. *Experimental "
                     "Wireless and the Wireless Engineer* 7, 536–541."),
        "source": _STD,
        "used_for": ("the low-pass filter of the knee angle and the pedal forces, "
                     "pipeline/signal.py butterworth_zero_lag, docs/methods.md §5.3, §6.5"),
    },
    "winter-1990": {
        "citation": ("Winter, D.A., 1990. *Biomechanics and Motor Control of Human Movement*, "
                     "2nd ed. John Wiley & Sons, New York."),
        "source": _STD + "; seed 003 §4.4.4 cites \"Winter (1990)\"",
        "used_for": ("cut-off correction of the zero-lag Butterworth filter and residual "
                     "analysis of its cut-off, pipeline/signal.py, docs/methods.md §6.5"),
    },
    "newmiller-1988": {
        "citation": ("Newmiller, J., Hull, M.L., Zajac, F.E., 1988. A mechanically decoupled two "
                     "force component bicycle pedal dynamometer. *Journal of Biomechanics* 21, "
                     "375–386."),
        "source": ("standard citation; seed 003 §4.4 cites \"Newmiller et al. (1988)\" without a "
                   "reference list, identified as this paper"),
        "used_for": ("the force pedals and the linear extrapolation over the "
                     "pedal-potentiometer gap, pipeline/cycling/pedal.py, docs/methods.md §6.4"),
    },
    # --- statistics (docs/methods.md §7) ---
    "vincent-1995": {
        "citation": "Vincent, W.J., 1995. *Statistics in Kinesiology*. Human Kinetics, Champaign.",
        "source": _Q000,
        "used_for": ("the thesis's reference for the Greenhouse–Geisser adjustment when "
                     "sphericity is violated, docs/methods.md §7.2"),
    },
    "mauchly-1940": {
        "citation": ("Mauchly, J.W., 1940. Significance test for sphericity of a normal n-variate "
                     "distribution. *Annals of Mathematical Statistics* 11, 204–209."),
        "source": _STD,
        "used_for": ("the sphericity test that decides whether the ANOVA p is "
                     "Greenhouse–Geisser corrected, pipeline/stats/anova.py, docs/methods.md §7.2"),
    },
    "greenhouse-geisser-1959": {
        "citation": ("Greenhouse, S.W., Geisser, S., 1959. On methods in the analysis of profile "
                     "data. *Psychometrika* 24, 95–112."),
        "source": _STD,
        "used_for": ("the ε correction of the repeated-measures ANOVA degrees of freedom, "
                     "pipeline/stats/anova.py, docs/methods.md §7.2"),
    },
    "holm-1979": {
        "citation": ("Holm, S., 1979. A simple sequentially rejective multiple test procedure. "
                     "*Scandinavian Journal of Statistics* 6, 65–70."),
        "source": _STD,
        "used_for": ("the adjusted p of the ANOVA contrasts (p_holm), pipeline/stats/anova.py, "
                     "docs/methods.md §7.2"),
    },
    "cohen-1988": {
        "citation": ("Cohen, J., 1988. *Statistical Power Analysis for the Behavioral Sciences*, "
                     "2nd ed. Lawrence Erlbaum Associates, Hillsdale, NJ."),
        "source": _STD,
        "used_for": ("Cohen's d of the paired contrasts and model comparisons, "
                     "pipeline/stats/anova.py, pipeline/stats/agreement.py"),
    },
    "lakens-2013": {
        "citation": ("Lakens, D., 2013. Calculating and reporting effect sizes to facilitate "
                     "cumulative science: a practical primer for t-tests and ANOVAs. *Frontiers "
                     "in Psychology* 4, 863. doi:10.3389/fpsyg.2013.00863"),
        "source": _STD,
        "used_for": ("the d_av form of Cohen's d for paired data (pingouin's paired d), "
                     "pipeline/inference.py, docs/methods.md §7"),
    },
    "olejnik-algina-2003": {
        "citation": ("Olejnik, S., Algina, J., 2003. Generalized eta and omega squared "
                     "statistics: measures of effect size for some common research designs. "
                     "*Psychological Methods* 8, 434–447."),
        "source": _STD,
        "used_for": ("the generalised η² reported with every ANOVA (ng2), "
                     "pipeline/stats/anova.py, docs/methods.md §7.2"),
    },
    "bakeman-2005": {
        "citation": ("Bakeman, R., 2005. Recommended effect size statistics for repeated "
                     "measures designs. *Behavior Research Methods* 37, 379–384."),
        "source": _STD,
        "used_for": ("the repeated-measures formulae of generalised η² that pingouin's "
                     "rm_anova follows, pipeline/stats/anova.py"),
    },
    "cameron-miller-2015": {
        "citation": ("Cameron, A.C., Miller, D.L., 2015. A practitioner's guide to "
                     "cluster-robust inference. *Journal of Human Resources* 50, 317–372."),
        "source": _STD,
        "used_for": ("the CR1 cluster-robust (by subject) standard errors with G − 1 degrees of "
                     "freedom of the stepwise regressions and the peak angles, "
                     "pipeline/stats/peaks.py, docs/methods.md §7.3–7.4"),
    },
    "oehlert-1992": {
        "citation": ("Oehlert, G.W., 1992. A note on the delta method. *The American "
                     "Statistician* 46, 27–29."),
        "source": _STD,
        "used_for": ("the delta-method standard error of the peak firing angle −a/(2b), "
                     "pipeline/stats/peaks.py, docs/methods.md §7.4"),
    },
    "kirkup-1994": {
        "citation": ("Kirkup, L., 1994. *Experimental Methods: An Introduction to the Analysis "
                     "and Presentation of Data*. John Wiley & Sons."),
        "source": ("standard citation; seed 003 §4.4.4 cites \"(Kirkup, 1994)\" without a "
                   "reference list, identified as this book"),
        "used_for": ("the thesis's error propagation of the peak firing angle "
                     "(003 Eq. 4.4.4.5–4.4.4.6), pipeline/stats/peaks.py, docs/methods.md §7.4"),
    },
    "efron-tibshirani-1993": {
        "citation": ("Efron, B., Tibshirani, R.J., 1993. *An Introduction to the Bootstrap*. "
                     "Chapman & Hall, New York."),
        "source": _STD,
        "used_for": ("the percentile bootstrap over subjects of the peak firing angle, "
                     "pipeline/stats/peaks.py, docs/methods.md §7.4"),
    },
    "apa-2020": {
        "citation": ("American Psychological Association, 2020. *Publication Manual of the "
                     "American Psychological Association*, 7th ed. American Psychological "
                     "Association, Washington, DC."),
        "source": _STD,
        "used_for": ("the reporting style of F, t, p and effect sizes, pipeline/inference.py, "
                     "pipeline/render.py"),
    },
    # --- numerical methods ---
    "petzold-1983": {
        "citation": ("Petzold, L., 1983. Automatic selection of methods for solving stiff and "
                     "nonstiff systems of ordinary differential equations. *SIAM Journal on "
                     "Scientific and Statistical Computing* 4, 136–148."),
        "source": _STD,
        "used_for": ("LSODA, the production integrator of the fibre ODEs "
                     "(scipy.integrate.odeint), pipeline/muscle/quadriceps.py, docs/model.md"),
    },
    "hairer-wanner-1996": {
        "citation": ("Hairer, E., Wanner, G., 1996. *Solving Ordinary Differential Equations II: "
                     "Stiff and Differential-Algebraic Problems*, 2nd ed. Springer, Berlin."),
        "source": _STD,
        "used_for": ("the Radau IIA reference integration (rtol 1e-10) that LSODA is checked "
                     "against, pipeline/muscle/quadriceps.py, docs/model.md"),
    },
    "storn-price-1997": {
        "citation": ("Storn, R., Price, K., 1997. Differential evolution – a simple and efficient "
                     "heuristic for global optimization over continuous spaces. *Journal of "
                     "Global Optimization* 11, 341–359."),
        "source": _STD,
        "used_for": ("the fallback global search of the muscle-model fits "
                     "(scipy.optimize.differential_evolution), pipeline/muscle/fitting.py"),
    },
    # --- software ---
    "vallat-2018": {
        "citation": ("Vallat, R., 2018. Pingouin: statistics in Python. *Journal of Open Source "
                     "Software* 3(31), 1026. doi:10.21105/joss.01026"),
        "source": _STD,
        "used_for": ("repeated-measures ANOVA, Mauchly's test, the Greenhouse–Geisser correction "
                     "and paired t-tests, pipeline/stats/, docs/methods.md §7"),
    },
    "seabold-perktold-2010": {
        "citation": ("Seabold, S., Perktold, J., 2010. Statsmodels: econometric and statistical "
                     "modeling with Python. In: *Proceedings of the 9th Python in Science "
                     "Conference*, pp. 92–96."),
        "source": _STD,
        "used_for": ("ordinary and cluster-robust least squares (weight fit, stepwise "
                     "regressions), docs/methods.md §5.3, §7.3"),
    },
    "virtanen-2020": {
        "citation": ("Virtanen, P., Gommers, R., Oliphant, T.E., et al., 2020. SciPy 1.0: "
                     "fundamental algorithms for scientific computing in Python. *Nature "
                     "Methods* 17, 261–272. doi:10.1038/s41592-019-0686-2"),
        "source": _STD,
        "used_for": ("filters, splines, curve_fit, pearsonr, ODE integration and optimisation "
                     "throughout (docs/methods.md, docs/model.md)"),
    },
    "harris-2020": {
        "citation": ("Harris, C.R., Millman, K.J., van der Walt, S.J., et al., 2020. Array "
                     "programming with NumPy. *Nature* 585, 357–362. "
                     "doi:10.1038/s41586-020-2649-2"),
        "source": _STD,
        "used_for": "array computation throughout",
    },
    "mckinney-2010": {
        "citation": ("McKinney, W., 2010. Data structures for statistical computing in Python. "
                     "In: *Proceedings of the 9th Python in Science Conference*, pp. 56–61."),
        "source": _STD,
        "used_for": "the processed tables (pandas), throughout",
    },
    "hunter-2007": {
        "citation": ("Hunter, J.D., 2007. Matplotlib: a 2D graphics environment. *Computing in "
                     "Science & Engineering* 9(3), 90–95. doi:10.1109/MCSE.2007.55"),
        "source": _STD,
        "used_for": "the report's figures, pipeline/render.py",
    },
}

# ---------------------------------------------------------------------------------------------
# Seed citations in prose

_SEP = r"(?:\s?,\s(?:and\s)?|\s(?:and|or|&amp;|&)\s|\s?[–-]\s?)"
_NUMS = r"(?:\d+(?:\.\d+)*)"
_RANGE = rf"(?:\s?[–-]\s?(?:§\s?)?{_NUMS})?"
_LOC = (rf"(?:§\s?{_NUMS}{_RANGE}"
        r"|Figs?\.?\s?\d{1,2}[A-Z]?(?!\d)(?:(?:\s?[–-]\s?|,\s?|\sand\s)\d{1,2}[A-Z]?(?!\d))*"
        rf"|Eqs?\.\s?(?:\({_NUMS}\)|{_NUMS}){_RANGE}"
        rf"|Tables?\s{_NUMS}{_RANGE}"
        r"|(?:App\.|Appendix)\s?(?:[A-Z]\b|\d+(?:\.\d+)*)"
        r"|(?:Ch\.|Chapter)\s?(?:[IVX]+\b|\d+))")
_LOCS = rf"{_LOC}(?:(?:,\s?|\sand\s){_LOC})*"
_SEED_PATTERN = (
    # "seed 003 §4.4.4", "Seed 000 Fig. 3", "seeds 000 and 003", "seeds 000, 001 and 003"
    rf"(?P<seed_kw>(?<![\w-])[Ss]eeds?\s(?P<seed_list>\d{{3}}(?:{_SEP}\d{{3}})*)(?!\d)"
    rf"(?:\s(?P<seed_loc>{_LOCS}))?)"
    # "000 Eq. 2", "(cf. 000 Fig. 3B)", "003 §4.2": a zero-led number followed by a locator,
    # not part of a longer number ("1000", "2.000") or of an identifier
    rf"|(?P<seed_bare>(?<![\w.,:/#+\-−–])(?P<bare_num>0\d\d)(?!\d)\s(?P<bare_loc>{_LOCS}))")

#: Seed citations as the report's prose writes them. Groups: ``seed_list`` (the number or numbers
#: after "seed"/"seeds") or ``bare_num`` (a zero-led number directly followed by a locator: §, Fig.,
#: Eq., Table, App., Ch.); :func:`seed_numbers` gives the numbers of a match.
SEED_CITATION = re.compile(_SEED_PATTERN)

_THREE = re.compile(r"\d{3}")


def seed_numbers(match: re.Match) -> list[str]:
    """The three-digit seed numbers of one :data:`SEED_CITATION` match, in order."""
    if match.group("seed_list") is not None:
        return _THREE.findall(match.group("seed_list"))
    return [match.group("bare_num")]


def cited_seeds(text: str) -> list[str]:
    """Every seed number cited in ``text`` (plain or HTML-escaped), in order, repeats kept."""
    return [n for m in SEED_CITATION.finditer(text) for n in seed_numbers(m)]


# ---------------------------------------------------------------------------------------------
# Method citations in prose

_AND = r"(?:&amp;|&|and)"
_POS = r"(?:&\#x27;s|'s|’s)?"
_NOT_CODE = r"(?!\.\w|_)"   # "scipy.stats", "pingouin_x" are code, "pingouin." is not


def _year(year: str) -> str:
    """Year after a name: ``Winter (1990)``, ``Winter 1990``, ``Winter, 1990``; brackets paired."""
    return rf"(?:\s\({year}[a-z]?\)|,?\s{year}[a-z]?)(?!\d)"


def _pair(first: str, second: str, year: str) -> str:
    return rf"{first}\s?(?:\s{_AND}\s|[–-]){second}(?:{_year(year)})?"


#: Unambiguous forms per method key, applied to HTML-escaped text. Author–year forms need the
#: year where the name alone is ambiguous in nmes's prose ("Hill model", "Delp curve").
_METHOD_FORMS: dict[str, list[str]] = {
    "hill-1938": [rf"Hill{_POS}{_year('1938')}"],
    "stern-1974": [rf"Stern{_year('1974')}"],
    "pierrynowski-morrison-1985": [_pair("Pierrynowski", "Morrison", "1985")],
    "pierrynowski-1995": [rf"Pierrynowski{_year('1995')}"],
    "delp-1990": [rf"Delp\set\sal\.{_POS}{_year('1990')}"],
    "stephenson-1989": [rf"Stephenson\set\sal\.{_POS}{_year('1989')}"],
    "walker-schrodt-1974": [_pair("Walker", "Schrodt", "1974")],
    "gordon-huxley-julian-1966": [rf"Gordon,\sHuxley\s{_AND}\sJulian(?:{_year('1966')})?"],
    "sinclair-2001": [rf"Sinclair{_POS}{_year('2001')}"],
    "burkholder-lieber-2001": [_pair("Burkholder", "Lieber", "2001")],
    "wickiewicz-1983": [rf"Wickiewicz(?:\set\sal\.)?{_year('1983')}"],
    "kellis-baltzopoulos-1999": [_pair("Kellis", "Baltzopoulos", "1999")],
    "hawkins-hull-1990": [_pair("Hawkins", "Hull", "1990")],
    "visser-1990": [rf"Visser\set\sal\.{_year('1990')}"],
    "nemeth-ohlsen-1985": [_pair("N[ée]meth", "Ohls[ée]n", "1985")],
    "zajac-1989": [rf"Zajac{_year('1989')}"],
    "pandy-1990": [rf"Pandy\set\sal\.{_POS}{_year('1990')}"],
    "carroll-1989": [rf"Carroll\set\sal\.{_year('1989')}"],
    "butterworth-1930": [rf"Butterworth{_year('1930')}"],
    "winter-1990": [rf"Winter{_POS}{_year('1990')}"],
    "newmiller-1988": [rf"Newmiller\set\sal\.{_year('1988')}"],
    "vincent-1995": [rf"Vincent{_year('1995')}"],
    "mauchly-1940": [rf"Mauchly(?:{_year('1940')})?"],
    "greenhouse-geisser-1959": [_pair("Greenhouse", "Geisser", "1959")],
    "holm-1979": [rf"Holm(?:{_year('1979')})?"],
    "cohen-1988": [rf"Cohen{_year('1988')}", rf"Cohen{_POS}(?=\sd(?:\b|_))"],
    "lakens-2013": [rf"Lakens{_year('2013')}"],
    "olejnik-algina-2003": [_pair("Olejnik", "Algina", "2003")],
    "bakeman-2005": [rf"Bakeman{_year('2005')}"],
    "cameron-miller-2015": [_pair("Cameron", "Miller", "2015")],
    "oehlert-1992": [rf"Oehlert{_year('1992')}"],
    "kirkup-1994": [rf"Kirkup{_year('1994')}"],
    "efron-tibshirani-1993": [_pair("Efron", "Tibshirani", "1993")],
    "petzold-1983": [rf"Petzold{_year('1983')}", r"LSODA"],
    "hairer-wanner-1996": [_pair("Hairer", "Wanner", "1996")],
    "storn-price-1997": [_pair("Storn", "Price", "1997")],
    "vallat-2018": [rf"Vallat{_year('2018')}", rf"[Pp]ingouin{_NOT_CODE}"],
    "seabold-perktold-2010": [_pair("Seabold", "Perktold", "2010"),
                              rf"[Ss]tatsmodels{_NOT_CODE}"],
    "virtanen-2020": [rf"Virtanen\set\sal\.{_year('2020')}", rf"(?:SciPy|scipy){_NOT_CODE}"],
}

_METHOD_GROUPS = {f"m{i}": key for i, key in enumerate(_METHOD_FORMS)}
_METHOD_PATTERN = "|".join(
    rf"(?P<{g}>(?<![\w-])(?:{'|'.join(_METHOD_FORMS[k])})(?!\w))"
    for g, k in _METHOD_GROUPS.items())

#: Unambiguous citations of :data:`METHODS` in (HTML-escaped) prose: author–year forms
#: ("Winter 1990", "Delp et al. (1990)"), two-author names ("Kellis & Baltzopoulos",
#: "Greenhouse–Geisser"), and single eponyms ("Mauchly", "Holm", "Cohen's d", "LSODA",
#: "pingouin", "statsmodels", "SciPy"; a software name followed by "." or "_" is code, not
#: cited). :func:`method_key` gives a match's key.
METHOD_CITATION = re.compile(_METHOD_PATTERN)

_ALL = re.compile(rf"(?P<seedcite>{_SEED_PATTERN})|(?P<methodcite>{_METHOD_PATTERN})")
#: What every seed citation contains ("seed 003", "seeds 000", or a bare "003 " before its
#: locator): a quick test that rules most text out before :data:`_ALL` is tried at every position.
SEED_HINT = re.compile(r"[Ss]eeds?\s\d{3}|0\d\d\s")


def method_key(match: re.Match) -> str:
    """The :data:`METHODS` key of one :data:`METHOD_CITATION` match."""
    for group, key in _METHOD_GROUPS.items():
        if match.group(group) is not None:
            return key
    raise ValueError(f"not a method citation: {match.group(0)!r}")


def anchor(key: str) -> str:
    """The id of a reference's ``<li>``: ``ref-seed-003``, ``ref-winter-1990``."""
    return f"ref-{key}"


def _a(key: str, text: str) -> str:
    return f'<a class="cite" href="#{anchor(key)}">{text}</a>'


def _link_seeds(m: re.Match) -> str:
    nums = seed_numbers(m)
    whole = m.group(0)
    if len(nums) == 1:
        key = f"seed-{nums[0]}"
        return _a(key, whole) if key in SEEDS else whole
    # several numbers: each its own link, the words between them (and a locator) as they were
    start = m.start("seed_list") - m.start()
    out, pos = [], 0
    for n in _THREE.finditer(m.group("seed_list")):
        a, b = start + n.start(), start + n.end()
        key = f"seed-{n.group(0)}"
        out.append(whole[pos:a])
        out.append(_a(key, n.group(0)) if key in SEEDS else n.group(0))
        pos = b
    out.append(whole[pos:])
    return "".join(out)


def link_citations(text: str, methods: bool = True) -> str:
    """Wrap every seed citation (and, with ``methods``, every method citation) in a link.

    Parameters
    ----------
    text : str
        HTML-escaped text without tags (``html.escape`` of a sentence).
    methods : bool, default True
        Also link :data:`METHOD_CITATION` matches to ``#ref-<method key>``.

    Returns
    -------
    str
        ``text`` with ``<a class="cite" href="#ref-seed-003">seed 003 §4.4.4</a>`` (one link per
        number for "seeds 000 and 003") and ``<a class="cite" href="#ref-winter-1990">Winter
        1990</a>``. A seed number that is not in :data:`SEEDS` is left unlinked.
    """
    if not methods and not SEED_HINT.search(text):     # most table cells: no seed cited
        return text

    def repl(m: re.Match) -> str:
        if m.group("seedcite") is not None:
            return _link_seeds(m)
        if not methods:
            return m.group(0)
        return _a(method_key(m), m.group(0))

    return _ALL.sub(repl, text)


_HREF = re.compile(r'href="#ref-([\w-]+)"')


def cited_keys(html_text: str) -> set[str]:
    """Keys of :data:`SEEDS` and :data:`METHODS` that ``html_text`` links to (``#ref-KEY``)."""
    return {k for k in _HREF.findall(html_text) if k in SEEDS or k in METHODS}


# ---------------------------------------------------------------------------------------------
# The section

_ITALIC = re.compile(r"\*(.+?)\*")
_DOI = re.compile(r"doi:(10\.\d{4,9}/[^\s<]*[^\s<.,;])")
_URL = re.compile(r"&lt;(https?://[^\s&]+)&gt;")


def _citation_html(citation: str) -> str:
    """Escaped citation, ``*…*`` as italics, DOIs and ``<url>`` as links."""
    out = _ITALIC.sub(r"<i>\1</i>", html.escape(citation))
    out = _DOI.sub(r'doi:<a href="https://doi.org/\1">\1</a>', out)
    return _URL.sub(r'&lt;<a href="\1">\1</a>&gt;', out)


def _note_html(note: str) -> str:
    """Escaped note with its seed citations linked."""
    return link_citations(html.escape(note), methods=False)


def references_html(cited: set[str] | None = None) -> str:
    """The References section: seeds, then methods and software, each ``<li id="ref-KEY">``.

    Parameters
    ----------
    cited : set of str, optional
        Keys to list (e.g. :func:`cited_keys` of the report's body); unknown keys are ignored.
        ``None`` (default): every seed and every method.

    Returns
    -------
    str
        ``<h2 id="references">References</h2>`` and two ``<ol>`` lists (seeds in number order,
        methods alphabetically by key), each item the escaped citation followed by a
        ``<span class="note">`` saying what nmes takes from it or uses it for. A list with no
        item is left out.
    """
    def keep(key: str) -> bool:
        return cited is None or key in cited

    parts = ['<h2 id="references">References</h2>']
    seeds = [f'<li id="{anchor(k)}">{_citation_html(v["citation"])} <span class="note">File '
             f'{html.escape(v["file"])}; nmes takes {_note_html(v["takes"])}.</span></li>'
             for k, v in sorted(SEEDS.items()) if keep(k)]
    if seeds:
        parts.append('<h3 id="references-seeds">Source documents (seeds)</h3>'
                     '<ol class="references">' + "".join(seeds) + "</ol>")
    methods = [f'<li id="{anchor(k)}">{_citation_html(v["citation"])} <span class="note">'
               f'Used for {_note_html(v["used_for"])}.</span></li>'
               for k, v in sorted(METHODS.items()) if keep(k)]
    if methods:
        parts.append('<h3 id="references-methods">Methods and software</h3>'
                     '<ol class="references">' + "".join(methods) + "</ol>")
    return "".join(parts)
