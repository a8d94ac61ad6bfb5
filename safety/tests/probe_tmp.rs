use safety::*;
const MS: u64 = 1_000_000;
fn g(c: u8, v: f64) -> Result<GyroSample, FrameFault> {
    Ok(GyroSample {
        yaw_rate: v,
        status: 0,
        counter: c,
    })
}
fn o(c: u8, en: bool, dm: bool, sp: f64) -> Result<OperatorSample, FrameFault> {
    Ok(OperatorSample {
        enable: en,
        dead_man: dm,
        set_point: sp,
        counter: Some(c),
    })
}
#[test]
fn probe() {
    let mut s = Safety::new(Config::for_period(10 * MS));
    println!("{:?}", s.on_gyro(1, g(5, 0.0)));
    println!("nan c6 {:?}", s.on_gyro(2, g(6, f64::NAN)));
    println!(
        "c7 {:?} {:?}",
        s.on_gyro(3, g(7, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c7 status {:?}",
        s.on_gyro(
            4,
            Ok(GyroSample {
                yaw_rate: 0.0,
                status: 2,
                counter: 8
            })
        )
    );
    println!(
        "c9 {:?} {:?}",
        s.on_gyro(5, g(9, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c9 nan (repeat) {:?} {:?}",
        s.on_gyro(6, g(9, f64::NAN)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c12 nan (jump) {:?} {:?}",
        s.on_gyro(7, g(12, f64::NAN)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c13 {:?} {:?}",
        s.on_gyro(8, g(13, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c20 {:?} {:?}",
        s.on_gyro(9, g(20, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c14 {:?} {:?}",
        s.on_gyro(10, g(14, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    println!(
        "c0 jump {:?} {:?}",
        s.on_gyro(11, g(0, 0.0)),
        s.take_causes().collect::<Vec<_>>()
    );
    // edge right after a jump frame
    let mut s = Safety::new(Config::for_period(10 * MS));
    s.on_gyro(1000 * MS, g(0, 0.0));
    s.on_operator(1000 * MS, o(0, false, true, 1.0));
    s.evaluate(1000 * MS);
    s.on_gyro(1010 * MS, g(5, 0.0));
    s.on_operator(1011 * MS, o(1, true, true, 1.0));
    println!(
        "edge after jump: {:?} {:?}",
        s.evaluate(1012 * MS),
        s.take_events().collect::<Vec<_>>()
    );
    let mut s = Safety::new(Config::for_period(10 * MS));
    s.on_operator(1000 * MS, o(0, false, true, 1.0));
    s.on_operator(1001 * MS, o(0, false, true, 1.0));
    s.on_operator(1002 * MS, o(3, true, true, 1.0));
    println!(
        "op jump w/ edge: {:?} {:?} {:?}",
        s.evaluate(1012 * MS),
        s.take_events().collect::<Vec<_>>(),
        s.take_causes().collect::<Vec<_>>()
    );
    s.on_operator(1003 * MS, o(4, false, true, 1.0));
    println!(
        "op after: {:?} {:?} {:?}",
        s.evaluate(1012 * MS),
        s.take_events().collect::<Vec<_>>(),
        s.take_causes().collect::<Vec<_>>()
    );
    s.on_operator(1004 * MS, o(6, false, true, 1.0));
    println!(
        "op jump en0 disarmed: {:?} {:?} {:?}",
        s.evaluate(1012 * MS),
        s.take_events().collect::<Vec<_>>(),
        s.take_causes().collect::<Vec<_>>()
    );
    s.on_operator(1005 * MS, o(9, true, true, f64::NAN));
    s.on_operator(1006 * MS, o(10, true, true, 1.0));
    println!(
        "op nan then 10: {:?} {:?} {:?}",
        s.evaluate(1012 * MS),
        s.take_events().collect::<Vec<_>>(),
        s.take_causes().collect::<Vec<_>>()
    );
}
