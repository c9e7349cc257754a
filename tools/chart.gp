# chart.gp - renders radbake-chart's CSVs (make chart):
#   gnuplot -e "dir='build/chart'" tools/chart.gp
# speed-accuracy.png: RMS error against time per scene, one series per
#   method, the Pareto front as a line, the default circled.
# convergence.png: residual (dashed) and true RMS error (solid) against
#   time, one bake per method per scene (default size and rays).
if (!exists("dir")) dir = 'build/chart'
set datafile separator ","
set terminal pngcairo size 1500,500 font ",10" noenhanced
set logscale xy
set format x "%g"
set format y "%g"
set grid
set key top right font ",9"
scenes = "cornell level furnace"
methods = "area area+overshoot point point+overshoot"
colors = "#1f77b4 #17becf #d62728 #ff7f0e"
sweep = dir.'/sweep.csv'
front = dir.'/front.csv'

# columns of sweep.csv: 1 scene, 2 method, 11 vary, 12 threshold, 13 time_s,
# 19 rms, 26 is_default
set output dir.'/speed-accuracy.png'
set multiplot layout 1,3 title "radbake: RMS relative error of patch radiance against time (log-log), per bench scene"
do for [s in scenes] {
    set title s
    set xlabel "time, s (setup + solve)"
    set ylabel "area-weighted RMS relative error"
    plot for [i=1:words(methods)] sweep using \
            ((strcol(1) eq s && strcol(2) eq word(methods,i) && strcol(11) eq "-") ? $13 : NaN):19 \
            with points pt 7 ps 0.7 lc rgb word(colors,i) title word(methods,i), \
         sweep using ((strcol(1) eq s && strcol(11) ne "-") ? $13 : NaN):19 \
            with points pt 2 ps 1 lc rgb "#7f7f7f" title "one setting changed", \
         front using ((strcol(1) eq s) ? $2 : NaN):3 with steps lw 1.5 lc rgb "black" title "Pareto front", \
         sweep using ((strcol(1) eq s && $26 == 1) ? $13 : NaN):19 \
            with points pt 6 ps 2.5 lw 2 lc rgb "black" title "default"
}
unset multiplot

# columns of convergence.csv: 1 scene, 2 method, 4 time_s, 5 residual, 6 rms
conv = dir.'/convergence.csv'
set output dir.'/convergence.png'
set multiplot layout 1,3 title "radbake: residual (dashed) and true RMS error (solid) against time, default settings per method"
do for [s in scenes] {
    set title s
    set xlabel "time, s"
    set ylabel "residual / RMS error"
    plot for [i=1:words(methods)] conv using ((strcol(1) eq s && strcol(2) eq word(methods,i)) ? $4 : NaN):6 \
            with lines lw 1.5 lc rgb word(colors,i) title word(methods,i).' error', \
         for [i=1:words(methods)] conv using ((strcol(1) eq s && strcol(2) eq word(methods,i)) ? $4 : NaN):5 \
            with lines dt 2 lc rgb word(colors,i) notitle
}
unset multiplot

# luxels.png: the Cornell box's lightmap as a viewer reads it (the luxel
# phase at the default luxel, bilinear through the UVs) against the path
# tracer at points of its floor and back wall, beside the patches' and the
# faces' error of the same bakes (threshold 1e-3): columns 6 patch_factor,
# 21 face_rms, 28 luxel_rms.
set terminal pngcairo size 1100,500 font ",10" noenhanced
set output dir.'/luxels.png'
set key outside right top font ",9"
set title "cornell: error against time at threshold 1e-3, per method"
set xlabel "time, s (setup + solve; the luxel phase not counted)"
set ylabel "RMS relative error"
plot for [i=1:words(methods)] sweep using \
        ((strcol(1) eq "cornell" && strcol(2) eq word(methods,i) && $28 == $28) ? $13 : NaN):28 \
        with points pt 7 ps 1 lc rgb word(colors,i) title word(methods,i).': luxels (viewer vs path tracer)', \
     for [i=1:words(methods)] sweep using \
        ((strcol(1) eq "cornell" && strcol(2) eq word(methods,i) && $28 == $28) ? $13 : NaN):19 \
        with points pt 6 ps 1 lc rgb word(colors,i) title word(methods,i).': patches', \
     for [i=1:words(methods)] sweep using \
        ((strcol(1) eq "cornell" && strcol(2) eq word(methods,i) && $28 == $28) ? $13 : NaN):21 \
        with points pt 4 ps 1 lc rgb word(colors,i) title word(methods,i).': faces'

# adaptive.png: uniform against adaptive patches (refine.h), at the default
# method and threshold 1e-3: face error (what a face's brightness shows)
# against the patch count, per scene; the Cornell box's lightmap error
# (luxels read through the UVs against the path tracer) beside it.
set terminal pngcairo size 1500,500 font ",10" noenhanced
set output dir.'/adaptive.png'
set multiplot layout 1,3 title "radbake: uniform against adaptive patches, area method, 4 rays, threshold 1e-3"
set key inside top right font ",9"
set xlabel "patches"
set ylabel "RMS relative error of face means"
lcolors = "#2ca02c #9467bd #8c564b"
do for [s in "cornell level"] {
    set title s.": face error"
    plot sweep using ((strcol(1) eq s && strcol(2) eq "area" && $5 == 4 && $12 == 0.001 && $30 == 0 && strcol(11) eq "-") ? $16 : NaN):21 \
            with points pt 7 ps 1.3 lc rgb "#1f77b4" title "uniform (patch size x2, 1.4, 1, 0.7)", \
         for [i=1:3] sweep using ((strcol(1) eq s && $12 == 0.001 && $30 == i+0) ? $16 : NaN):21 \
            with points pt 5 ps 1.3 lc rgb word(lcolors,i) title "adaptive ".i." levels (x1, 0.7, 0.5)"
}
set title "cornell: lightmap error (luxels vs path tracer)"
set ylabel "RMS relative error of luxels"
plot sweep using ((strcol(1) eq "cornell" && strcol(2) eq "area" && $5 == 4 && $12 == 0.001 && $30 == 0 && strcol(11) eq "-" && $28 == $28) ? $16 : NaN):28 \
        with points pt 7 ps 1.3 lc rgb "#1f77b4" title "uniform", \
     for [i=1:3] sweep using ((strcol(1) eq "cornell" && $12 == 0.001 && $30 == i+0 && $28 == $28) ? $16 : NaN):28 \
        with points pt 5 ps 1.3 lc rgb word(lcolors,i) title "adaptive ".i." levels"
unset multiplot
